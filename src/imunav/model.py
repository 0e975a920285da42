"""The one in-memory model of a recording.

Frames and units (see ``docs/conventions.md``):

* Body frame ``_b``: the IMU's axes as mounted; the VN-100 reports x forward, y right,
  z down (FRD). At rest and level the specific force z is about -9.8 m/s^2.
* Navigation frame for attitude: NED; yaw clockwise from north.
* SI inside: m/s^2, rad/s, tesla, radians, seconds. Degrees only where a name says
  ``_deg`` (latitude/longitude are always degrees).
* Time: ``stamp_s`` is float64 UNIX seconds on the one clock chosen for the stream
  (see :class:`StreamInfo`). Raw stamps are kept as int64 nanoseconds, untouched.

Records are frozen dataclasses holding numpy arrays; readers and simulators build them,
algorithms read them. Nothing here touches files.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from .errors import StreamNotFoundError

__all__ = [
    "ImuData",
    "GpsData",
    "StreamInfo",
    "TopicInfo",
    "Recording",
    "estimate_rate",
    "find_gaps",
    "combine",
]


@dataclass(frozen=True, eq=False)
class ImuData:
    """IMU samples of one stream, sorted by time.

    All arrays have the same first dimension N.
    """

    stamp_s: np.ndarray
    """(N,) float64: UNIX seconds on the chosen clock (strictly increasing after import)."""
    acc_b: np.ndarray
    """(N, 3) float64: specific force in the body frame (FRD), m/s^2. NaN where absent."""
    gyro_b: np.ndarray
    """(N, 3) float64: angular rate in the body frame (FRD), rad/s. NaN where absent."""
    mag_b: np.ndarray
    """(N, 3) float64: magnetic field in the body frame (FRD), tesla. NaN where absent."""
    ypr: np.ndarray | None = None
    """(N, 3) float64 or None: the unit's own yaw, pitch, roll in radians (NED; yaw
    clockwise from magnetic north, as the VN-100 reports it). None when not recorded."""
    header_stamp_ns: np.ndarray | None = None
    """(N,) int64 or None: the raw header stamps as recorded (0 where zero), ns."""
    receive_stamp_ns: np.ndarray | None = None
    """(N,) int64 or None: the bag's receive (log) time, ns."""

    def __len__(self) -> int:
        return int(self.stamp_s.shape[0])

    @property
    def has_mag(self) -> bool:
        return bool(np.isfinite(self.mag_b).any())

    def select(self, index: np.ndarray | slice) -> ImuData:
        """The samples at ``index`` (a boolean mask, integer indices or a slice)."""

        def pick(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[index]

        return ImuData(
            stamp_s=self.stamp_s[index],
            acc_b=self.acc_b[index],
            gyro_b=self.gyro_b[index],
            mag_b=self.mag_b[index],
            ypr=pick(self.ypr),
            header_stamp_ns=pick(self.header_stamp_ns),
            receive_stamp_ns=pick(self.receive_stamp_ns),
        )


@dataclass(frozen=True, eq=False)
class GpsData:
    """GPS fixes of one stream, sorted by time. All arrays have length M.

    ``utm_e_m``/``utm_n_m`` are computed from latitude/longitude with pyproj in one UTM
    zone for the whole stream (the zone of the first fix), so that the track is
    continuous; ``utm_zone``/``utm_band`` name that zone.
    """

    stamp_s: np.ndarray
    """(M,) float64: UNIX seconds on the chosen clock."""
    lat_deg: np.ndarray
    """(M,) float64: WGS-84 latitude, degrees north."""
    lon_deg: np.ndarray
    """(M,) float64: WGS-84 longitude, degrees east (west negative)."""
    alt_m: np.ndarray
    """(M,) float64: altitude above mean sea level, m (NaN where absent)."""
    utm_e_m: np.ndarray
    """(M,) float64: UTM easting in ``utm_zone``, m."""
    utm_n_m: np.ndarray
    """(M,) float64: UTM northing in ``utm_zone``, m (southern hemisphere: +10,000 km)."""
    utm_zone: int
    """UTM zone number (1-60) used for the whole stream."""
    utm_band: str
    """UTM latitude band letter of the first fix (e.g. 'T')."""
    fix_quality: np.ndarray
    """(M,) int16: GGA fix quality (0 none, 1 GPS, 2 DGPS, 4 RTK...); -1 when unknown."""
    hdop: np.ndarray
    """(M,) float64: horizontal dilution of precision (NaN where absent)."""
    num_sats: np.ndarray
    """(M,) int16: satellites used (-1 where unknown)."""
    speed_mps: np.ndarray
    """(M,) float64: speed over ground from RMC/VTG, m/s (NaN where absent)."""
    course_rad: np.ndarray
    """(M,) float64: course over ground from RMC/VTG, radians clockwise from true north
    (NaN where absent)."""
    header_stamp_ns: np.ndarray | None = None
    """(M,) int64 or None: the raw header stamps as recorded, ns."""
    receive_stamp_ns: np.ndarray | None = None
    """(M,) int64 or None: the bag's receive (log) time, ns."""

    def __len__(self) -> int:
        return int(self.stamp_s.shape[0])

    def select(self, index: np.ndarray | slice) -> GpsData:
        """The fixes at ``index`` (a boolean mask, integer indices or a slice)."""

        def pick(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[index]

        return replace(
            self,
            stamp_s=self.stamp_s[index],
            lat_deg=self.lat_deg[index],
            lon_deg=self.lon_deg[index],
            alt_m=self.alt_m[index],
            utm_e_m=self.utm_e_m[index],
            utm_n_m=self.utm_n_m[index],
            fix_quality=self.fix_quality[index],
            hdop=self.hdop[index],
            num_sats=self.num_sats[index],
            speed_mps=self.speed_mps[index],
            course_rad=self.course_rad[index],
            header_stamp_ns=pick(self.header_stamp_ns),
            receive_stamp_ns=pick(self.receive_stamp_ns),
        )


@dataclass(frozen=True)
class StreamInfo:
    """Provenance of one imported stream: where it came from and what was inferred."""

    kind: Literal["imu", "gps"]
    source: str
    """Path of the file (or bag directory) the stream was read from."""
    topic: str | None
    """Bag topic, or None for CSV / text logs."""
    msgtype: str | None
    """Message type (e.g. 'vn_driver/msg/Vectornav'), the CSV layout or the log kind."""
    count: int
    """Number of samples kept."""
    rate_hz: float
    """Median sample rate, Hz (NaN with fewer than two samples)."""
    duration_s: float
    """Last minus first stamp, s."""
    clock: str
    """Which clock ``stamp_s`` is on: 'header', 'receive', 'csv', 'log', 'gps_utc', 'sim'..."""
    clock_reason: str = ""
    """Why that clock was chosen (human sentence)."""
    mag_units: str | None = None
    """'gauss' or 'tesla': the unit the magnetometer was recorded in (IMU only)."""
    inferences: tuple[str, ...] = ()
    """Everything the reader inferred (units, layout, clock), one sentence each."""
    gaps: tuple[tuple[float, float], ...] = ()
    """(start stamp_s, length s) of every gap longer than 3 sample periods."""
    skipped: dict[str, int] = field(default_factory=dict)
    """Records skipped, by reason -> count. Nothing is skipped silently."""
    utc_offset_s: float | None = None
    """Tables with date-time text: its UTC offset (local minus UTC, s) as given, stated or
    inferred; NaN when nothing told it (taken as UTC); None without such text."""
    lon_evidence: tuple = ()
    """GPS only: the :class:`imunav.hemisphere.Evidence` on the longitude's sign, about the
    data as imported (the stated UTM zone, raw sentences, recorded UTM fields)."""

    def to_json(self) -> dict:
        return {
            "kind": self.kind,
            "source": self.source,
            "topic": self.topic,
            "msgtype": self.msgtype,
            "count": self.count,
            "rate_hz": None if not np.isfinite(self.rate_hz) else float(self.rate_hz),
            "duration_s": float(self.duration_s),
            "clock": self.clock,
            "clock_reason": self.clock_reason,
            "mag_units": self.mag_units,
            "inferences": list(self.inferences),
            "gaps": [[float(a), float(b)] for a, b in self.gaps],
            "skipped": dict(self.skipped),
        }


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag and what the importer did with it (nothing is dropped unsaid)."""

    source: str
    """Path of the bag."""
    topic: str
    msgtype: str
    count: int
    """Messages of the topic in the bag."""
    use: str
    """'imu', 'gps', 'magnetometer', 'complement' (raw strings or velocity filling what
    the chosen stream lacks), 'unused' (a second stream of a kind) or 'skipped'."""
    reason: str = ""
    """Why, in a sentence (e.g. 'not a sensor stream: ROS log messages')."""

    def to_json(self) -> dict:
        return {"source": self.source, "topic": self.topic, "msgtype": self.msgtype,
                "count": self.count, "use": self.use, "reason": self.reason}


@dataclass(frozen=True, eq=False)
class Recording:
    """One recording: at most one IMU stream and one GPS stream, on comparable clocks."""

    imu: ImuData | None
    gps: GpsData | None
    streams: tuple[StreamInfo, ...] = ()
    warnings: tuple[str, ...] = ()
    sources: tuple[str, ...] = ()
    topics: tuple[TopicInfo, ...] = ()
    """Every topic of the bags read, with what was done with it (empty for CSV / logs)."""

    def _found(self) -> str:
        if not self.streams:
            return "no IMU or GPS stream was found"
        return "found: " + ", ".join(
            f"{s.kind} {s.topic or ''} {s.msgtype or ''}".strip() for s in self.streams
        )

    def require_imu(self, purpose: str = "this step") -> ImuData:
        """The IMU stream, or a :class:`StreamNotFoundError` naming the sources."""
        if self.imu is None or len(self.imu) == 0:
            raise StreamNotFoundError(
                f"{', '.join(self.sources) or 'recording'}: no IMU stream for {purpose} "
                f"({self._found()}); pass the file that holds the IMU messages"
            )
        return self.imu

    def require_gps(self, purpose: str = "this step") -> GpsData:
        """The GPS stream, or a :class:`StreamNotFoundError` naming the sources."""
        if self.gps is None or len(self.gps) == 0:
            raise StreamNotFoundError(
                f"{', '.join(self.sources) or 'recording'}: no GPS stream for {purpose} "
                f"({self._found()}); pass the file that holds the GPS fixes too"
            )
        return self.gps

    @property
    def t0(self) -> float:
        """The first IMU stamp (or first GPS stamp without IMU): the origin of ``t``."""
        if self.imu is not None and len(self.imu):
            return float(self.imu.stamp_s[0])
        if self.gps is not None and len(self.gps):
            return float(self.gps.stamp_s[0])
        return 0.0


def estimate_rate(stamp_s: np.ndarray) -> float:
    """Median sample rate of sorted stamps, Hz (NaN with fewer than two samples)."""
    if stamp_s.shape[0] < 2:
        return float("nan")
    dt = np.diff(stamp_s)
    dt = dt[dt > 0]
    if dt.size == 0:
        return float("nan")
    return float(1.0 / np.median(dt))


def find_gaps(stamp_s: np.ndarray, factor: float = 3.0) -> tuple[tuple[float, float], ...]:
    """Gaps longer than ``factor`` median sample periods: (start stamp, length) each."""
    if stamp_s.shape[0] < 3:
        return ()
    dt = np.diff(stamp_s)
    med = np.median(dt[dt > 0]) if np.any(dt > 0) else 0.0
    if med <= 0:
        return ()
    idx = np.flatnonzero(dt > factor * med)
    return tuple((float(stamp_s[i]), float(dt[i])) for i in idx)


def combine(recordings: list[Recording]) -> Recording:
    """Several recordings of the same run (e.g. an IMU file and a GPS file) as one.

    Takes the IMU stream from the first recording that has one and the GPS stream from
    the first that has one; a second stream of the same kind is reported as a warning.
    """
    imu = gps = None
    warnings: list[str] = []
    streams: list[StreamInfo] = []
    sources: list[str] = []
    topics: list[TopicInfo] = []
    for rec in recordings:
        warnings.extend(rec.warnings)
        sources.extend(rec.sources)
        topics.extend(rec.topics)
        for s in rec.streams:
            streams.append(s)
        if rec.imu is not None:
            if imu is None:
                imu = rec.imu
            else:
                warnings.append(
                    f"{', '.join(rec.sources)}: a second IMU stream was ignored; "
                    "the first one found is used"
                )
        if rec.gps is not None:
            if gps is None:
                gps = rec.gps
            else:
                warnings.append(
                    f"{', '.join(rec.sources)}: a second GPS stream was ignored; "
                    "the first one found is used"
                )
    return Recording(
        imu=imu, gps=gps, streams=tuple(streams), warnings=tuple(warnings), sources=tuple(sources),
        topics=tuple(topics),
    )
