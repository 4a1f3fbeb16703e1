"""The one place where degrees meet radians.

Inside tractionlab every angle is in radians. Degrees appear only at the edges people
touch (TOML files, CLI flags, plot axes) and are converted with these two functions.
"""

from __future__ import annotations

import numpy as np

__all__ = ["deg", "to_deg"]


def deg(value_deg):
    """Radians from degrees (scalars or arrays)."""
    return np.deg2rad(value_deg) if np.ndim(value_deg) else float(np.deg2rad(value_deg))


def to_deg(value_rad):
    """Degrees from radians (scalars or arrays)."""
    return np.rad2deg(value_rad) if np.ndim(value_rad) else float(np.rad2deg(value_rad))
