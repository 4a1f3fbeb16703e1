"""The one place where degrees meet radians.

Inside tractionlab every angle is in radians. Degrees appear only at the edges people
touch (TOML files, CLI flags, plot axes) and are converted with these two functions.
"""

from __future__ import annotations

import numpy as np

__all__ = ["deg", "to_deg"]


def deg(value_deg):
    """Convert degrees to radians (scalars or arrays).

    Parameters
    ----------
    value_deg : float or array_like
        An angle or angles, degrees.

    Returns
    -------
    float or numpy.ndarray
        The same in radians (a float for a scalar).
    """
    return np.deg2rad(value_deg) if np.ndim(value_deg) else float(np.deg2rad(value_deg))


def to_deg(value_rad):
    """Convert radians to degrees (scalars or arrays).

    Parameters
    ----------
    value_rad : float or array_like
        An angle or angles, rad.

    Returns
    -------
    float or numpy.ndarray
        The same in degrees (a float for a scalar).
    """
    return np.rad2deg(value_rad) if np.ndim(value_rad) else float(np.rad2deg(value_rad))
