"""Options of the importer: every inference it makes can be overridden here."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["ImportOptions", "DEFAULT_OPTIONS", "allowed_values"]


_MAG = Literal["auto", "gauss", "tesla", "milligauss", "microtesla", "nanotesla"]
_ANG = Literal["auto", "deg", "rad"]
_CLOCK = Literal["auto", "header", "receive"]
_ONERR = Literal["skip", "raise"]
_LONSIGN = Literal["auto", "keep", "east", "west"]
_CHOICES = {"mag_units": _MAG, "angle_units": _ANG, "clock": _CLOCK, "on_error": _ONERR,
            "lon_sign": _LONSIGN}


def allowed_values(name: str) -> tuple[str, ...]:
    """The values the :class:`ImportOptions` field ``name`` accepts (e.g. for CLI choices)."""
    from typing import get_args

    return get_args(_CHOICES[name])


@dataclass(frozen=True)
class ImportOptions:
    """How to read a recording. ``"auto"`` means: infer, and say what was inferred."""

    mag_units: _MAG = "auto"
    """Magnetometer units in the file; auto infers from the field magnitude."""
    angle_units: _ANG = "auto"
    """Units of the unit's own yaw/pitch/roll in the file; auto infers from the range."""
    clock: _CLOCK = "auto"
    """Which stamp to use per stream; auto uses the header stamp when it is plausible
    epoch time consistent with the receive time, otherwise the receive time."""
    imu_topic: str | None = None
    """Force the IMU topic (with or without the leading slash)."""
    gps_topic: str | None = None
    """Force the GPS topic."""
    msg_dir: str | None = None
    """Folder of ``.msg`` files for bags without embedded definitions."""
    columns: str | None = None
    """Column spec for header-less CSV files: ``name=index,...``."""
    on_error: _ONERR = "skip"
    """Bad records: skip and count (default), or raise at the first."""
    timezone: str | None = None
    """Time zone of date-time text in tables (an IANA name such as ``America/New_York``,
    ``UTC`` or ``-04:00``); None infers it from another clock in the file."""
    lon_sign: _LONSIGN = "auto"
    """The GPS longitude's sign: auto checks it against the evidence (raw sentences' E/W,
    stated UTM zone, the magnetometer against WMM) and fixes a lost sign with a warning;
    keep leaves it as recorded; east / west force it (positive / negative)."""
    imu_rate_hz: float = 40.0
    """Sample rate assumed for ``$VNYMR`` logs without stamps (the VN-100's default), Hz."""

    def __post_init__(self) -> None:
        from ..errors import FormatError

        for name in _CHOICES:
            value = getattr(self, name)
            if value not in allowed_values(name):
                raise FormatError(f"ImportOptions.{name}={value!r}: use one of "
                                  + ", ".join(allowed_values(name)))
        if self.timezone is not None:
            import numpy as np

            from ._datetime import utc_offset_s

            utc_offset_s(self.timezone, np.zeros(1))  # FormatError naming --timezone
        if not (self.imu_rate_hz > 0):
            raise FormatError(f"ImportOptions.imu_rate_hz={self.imu_rate_hz!r}: must be > 0")


DEFAULT_OPTIONS = ImportOptions()
"""The defaults (frozen, so one shared instance is safe as a default argument)."""
