"""A winch drive's parameters, read strictly from a TOML file (one file per drive).

Each of the device's two cables is wound on a drum turned by a servo motor through a gear, under
a CiA 402 drive in cyclic synchronous torque mode. The file gives the numbers the master and the
simulated drive need to turn a cable tension into a motor torque and an encoder count into a
cable length (``src/tractionlab/device/data/winch_1.toml`` is the default of cable 1)::

    [drive]
    node_id = 1                  # CANopen node-ID, 1-127
    cable = 1                    # the cable the drum winds: 1 (anchor A1) or 2 (A2)
    gear_ratio = 15.0            # motor turns per drum turn
    drum_radius_m = 0.025        # m
    encoder_counts = 4096        # increments per motor turn
    torque_constant_nm_a = 0.0705
    rated_current_a = 10.0       # A: the per-mille unit of 0x6073 and 0x6078
    rated_torque_nm = 1.0        # N m: the per-mille unit of 0x6071, 0x6072 and 0x6077 (0x6076)
    current_limit_a = 25.0       # A: the drive's current limiter
    torque_slope_nm_s = 0.34     # N m/s: the quick-stop and fault-reaction ramp (0x6087)
    following_error_nm = 0.2     # N m: torque actual - target beyond this ...
    following_error_time_s = 0.05  # ... for this long is a following error (fault, EMCY 0x8611)
    eds = "cia402_winch.eds"     # optional: the drive's EDS (relative to this file, or shipped)

Position zero is the cable length at ``gamma = 0`` (the drives are homed with the leg straight);
winding in (a shorter cable) counts up.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from tractionlab.core import validation as v
from tractionlab.core.files import read_toml
from tractionlab.core.toml import Table, check_integers, number, whole
from tractionlab.core.validation import ValidationError

__all__ = ["DATA", "DriveParameters", "default_drives", "load_drive_parameters", "shipped"]

#: The package's data folder (EDS files and the default drive parameters).
DATA = "tractionlab.device.data"


def shipped(name: str) -> Path:
    """A file shipped in ``tractionlab/device/data`` (an EDS, a default drive file)."""
    path = Path(str(resources.files(DATA).joinpath(name)))
    if not path.is_file():
        raise ValidationError("file", name, "a file shipped in tractionlab/device/data")
    return path


@dataclass(frozen=True)
class DriveParameters:
    """One winch drive (see the module docstring for the file).

    Parameters
    ----------
    node_id : int
        CANopen node-ID, 1-127.
    cable : int
        0-based index of the cable the drum winds (the file says 1 or 2).
    gear_ratio : float
        Motor turns per drum turn (> 0).
    drum_radius : float
        m (> 0, at most 0.5).
    encoder_counts : int
        Encoder increments per motor turn (>= 1).
    torque_constant : float
        N m/A (> 0).
    rated_current : float
        A (> 0).
    rated_torque : float
        N m (> 0).
    current_limit : float
        A (> 0).
    torque_slope : float
        N m/s (> 0): the drive's own ramp to zero torque.
    following_error : float
        N m (> 0).
    following_error_time : float
        s (> 0).
    eds : str
        Path of the drive's EDS file.
    """

    node_id: int
    cable: int
    gear_ratio: float = 15.0
    drum_radius: float = 0.025
    encoder_counts: int = 4096
    torque_constant: float = 0.0705
    rated_current: float = 10.0
    rated_torque: float = 1.0
    current_limit: float = 25.0
    torque_slope: float = 0.34
    following_error: float = 0.2
    following_error_time: float = 0.05
    eds: str = ""

    def __post_init__(self) -> None:
        n = v.integer("drive.node_id", self.node_id)
        if not 1 <= n <= 127:
            raise ValidationError("drive.node_id", self.node_id, "a CANopen node-ID in [1, 127]")
        if v.integer("drive.cable", self.cable) not in (0, 1):
            raise ValidationError("drive.cable", self.cable, "cable 0 or 1 (0-based; 1 or 2 in a file)")
        for name in ("gear_ratio", "drum_radius", "torque_constant", "rated_current", "rated_torque",
                     "current_limit", "torque_slope", "following_error", "following_error_time"):  # fmt: skip
            object.__setattr__(self, name, v.positive(f"drive.{name}", getattr(self, name)))
        if self.drum_radius > 0.5:
            raise ValidationError("drive.drum_radius", self.drum_radius, "a drum radius in (0, 0.5] m")
        v.integer("drive.encoder_counts", self.encoder_counts, minimum=1)
        object.__setattr__(self, "eds", self.eds or str(shipped("cia402_winch.eds")))

    @property
    def torque_per_tension(self) -> float:
        """Motor torque per newton of cable tension, N m/N (``r / gear``; an ideal gear)."""
        return self.drum_radius / self.gear_ratio

    @property
    def torque_limit(self) -> float:
        """The largest motor torque the current limit allows, N m."""
        return self.torque_constant * self.current_limit

    @property
    def length_per_count(self) -> float:
        """Cable length per encoder increment, m."""
        return 2.0 * math.pi * self.drum_radius / (self.gear_ratio * self.encoder_counts)

    def per_mille(self, torque: float) -> float:
        """A motor torque (N m) in per mille of the rated torque (the unit of 0x6071 / 0x6077)."""
        return 1000.0 * torque / self.rated_torque

    def object_values(self) -> dict[tuple[int, int], int]:
        """The drive's parameter objects (index, subindex) -> raw value, as the drive holds them."""
        return {
            (0x6072, 0): min(round(self.per_mille(self.torque_limit)), 0xFFFF),
            (0x6073, 0): min(round(1000.0 * self.current_limit / self.rated_current), 0xFFFF),
            (0x6075, 0): round(1000.0 * self.rated_current),
            (0x6076, 0): round(1000.0 * self.rated_torque),
            (0x6087, 0): max(round(self.per_mille(self.torque_slope)), 1),
            (0x2065, 0): min(round(self.per_mille(self.following_error)), 0xFFFF),
            (0x2066, 0): min(round(1000.0 * self.following_error_time), 0xFFFF),
            (0x608F, 1): self.encoder_counts,
            (0x608F, 2): 1,
            (0x6091, 1): round(1000.0 * self.gear_ratio),
            (0x6091, 2): 1000,
        }


def _cable(name: str, value: Any) -> int:
    if isinstance(value, bool) or value not in (1, 2):
        raise ValidationError(name, value, "cable 1 (anchor A1) or 2 (A2)")
    return int(value) - 1


def _eds(name: str, value: Any, base: Path) -> str:
    """An EDS file: relative to the drive file, else one shipped in the package."""
    if not isinstance(value, str) or not value.strip():
        raise ValidationError(name, value, "an EDS file name")
    if (base / value).is_file():
        return str(base / value)
    try:
        return str(shipped(value))
    except ValidationError:
        raise ValidationError(name, value, "an existing EDS file (relative to the drive file, or shipped)") from None


_POSITIVE = number(0.0, low_open=True)
#: The optional keys of ``[drive]``: file key -> (field, check).
_KEYS = {
    "gear_ratio": ("gear_ratio", _POSITIVE),
    "drum_radius_m": ("drum_radius", number(0.0, 0.5, "m", low_open=True)),
    "encoder_counts": ("encoder_counts", whole(1)),
    "torque_constant_nm_a": ("torque_constant", _POSITIVE),
    "rated_current_a": ("rated_current", _POSITIVE),
    "rated_torque_nm": ("rated_torque", _POSITIVE),
    "current_limit_a": ("current_limit", _POSITIVE),
    "torque_slope_nm_s": ("torque_slope", _POSITIVE),
    "following_error_nm": ("following_error", _POSITIVE),
    "following_error_time_s": ("following_error_time", _POSITIVE),
}


def parse_drive_parameters(data: Any, *, base_dir: str | os.PathLike[str] = ".") -> DriveParameters:
    """Build :class:`DriveParameters` from the dict of a drive file (strict: unknown keys refused)."""
    check_integers(data)
    top = Table(data)
    tab = top.required_table("drive")
    fields: dict[str, Any] = {"node_id": tab.get("node_id", whole(1, 127)), "cable": tab.get("cable", _cable)}
    for key, (name, check) in _KEYS.items():
        if tab.has(key):
            fields[name] = tab.get(key, check)
    if tab.has("eds"):
        fields["eds"] = _eds(tab.name("eds"), tab.raw("eds"), Path(base_dir))
    tab.done()
    top.done()
    return DriveParameters(**fields)


def load_drive_parameters(path: str | os.PathLike[str]) -> DriveParameters:
    """Read a drive file (see the module docstring); a bad field raises :class:`ValidationError` naming it."""
    p = Path(path)
    return parse_drive_parameters(read_toml(p), base_dir=p.parent)


def default_drives() -> tuple[DriveParameters, DriveParameters]:
    """The shipped drives of cable 1 and cable 2 (``winch_1.toml``, ``winch_2.toml``)."""
    return (load_drive_parameters(shipped("winch_1.toml")), load_drive_parameters(shipped("winch_2.toml")))
