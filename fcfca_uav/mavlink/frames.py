"""Geodetic <-> local NED frames and MAVLink integer scalings. Pure functions, no I/O.

* Geodetic: WGS-84 latitude / longitude in degrees, altitude in metres above the
  ellipsoid-or-MSL datum the caller uses consistently (MAVLink's GLOBAL_POSITION_INT
  ``alt`` is MSL; what matters here is that origin and point use the same datum).
* Local NED: metres north, east, down of a :class:`GeoPoint` origin, on the tangent
  plane of the WGS-84 ellipsoid at that origin (exact, via ECEF; pymap3d does it).

Every vehicle has its own local origin (its home). A formation needs one shared origin
before relative positions mean anything: convert each vehicle's global position with
:func:`geodetic_to_ned_m` against the same origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d

from ..core.validate import finite_float

__all__ = [
    "FastGeodetic",
    "GeoPoint",
    "geodetic_to_ned_m",
    "ned_to_geodetic",
    "geodetic_to_ned_m_many",
    "ned_to_geodetic_many",
    "ned_between_m",
    "ardupilot_flat_ned_m",
    "ARDUPILOT_LATLON_TO_M",
    "to_e7",
    "from_e7",
    "to_mm",
    "from_mm",
    "to_cm",
    "from_cm",
    "INT32_MIN",
    "INT32_MAX",
]

INT32_MIN: int = -(2**31)
INT32_MAX: int = 2**31 - 1


def _wrap_lon_deg(lon: float) -> float:
    """Longitude into [-180, 180] (180 stays 180)."""
    if -180.0 <= lon <= 180.0:
        return lon
    w = (lon + 180.0) % 360.0 - 180.0
    return 180.0 if w == -180.0 and lon > 0 else w


@dataclass(frozen=True)
class GeoPoint:
    """A WGS-84 geodetic point: ``lat_deg`` in [-90, 90], ``lon_deg`` in [-180, 180]
    (degrees), ``alt_m`` metres (finite). ValueError names the offending field."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        lat = finite_float(self.lat_deg, "lat_deg")
        lon = finite_float(self.lon_deg, "lon_deg")
        alt = finite_float(self.alt_m, "alt_m")
        if not -90.0 <= lat <= 90.0:
            raise ValueError(f"lat_deg: must lie in [-90, 90], got {lat!r}")
        if not -180.0 <= lon <= 180.0:
            raise ValueError(f"lon_deg: must lie in [-180, 180], got {lon!r}")
        object.__setattr__(self, "lat_deg", lat)
        object.__setattr__(self, "lon_deg", lon)
        object.__setattr__(self, "alt_m", alt)

    @classmethod
    def from_mavlink(cls, lat_e7: int, lon_e7: int, alt_mm: int) -> "GeoPoint":
        """From MAVLink integers (degE7, degE7, mm), e.g. GLOBAL_POSITION_INT."""
        return cls(from_e7(lat_e7), from_e7(lon_e7), from_mm(alt_mm))

    def to_mavlink(self) -> tuple[int, int, int]:
        """(lat degE7, lon degE7, alt mm) integers for MAVLink messages."""
        return to_e7(self.lat_deg), to_e7(self.lon_deg), to_mm(self.alt_m)


def geodetic_to_ned_m(lat_deg: float, lon_deg: float, alt_m: float, origin: GeoPoint) -> np.ndarray:
    """Local NED position (m, shape (3,)) of a geodetic point relative to ``origin``.
    The point is validated like a :class:`GeoPoint`."""
    p = GeoPoint(lat_deg, lon_deg, alt_m)
    n, e, d = pymap3d.geodetic2ned(
        p.lat_deg, p.lon_deg, p.alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    return np.array([float(n), float(e), float(d)])


def ned_to_geodetic(pos_ned_m: object, origin: GeoPoint) -> GeoPoint:
    """The geodetic point at local NED ``pos_ned_m`` (m) from ``origin``."""
    v = np.asarray(pos_ned_m, dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"pos_ned_m: must have shape (3,), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"pos_ned_m: must be finite, got {v.tolist()}")
    lat, lon, alt = pymap3d.ned2geodetic(
        v[0], v[1], v[2], origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    return GeoPoint(float(lat), _wrap_lon_deg(float(lon)), float(alt))


def ned_between_m(origin: GeoPoint, point: GeoPoint) -> np.ndarray:
    """NED offset (m, shape (3,)) of ``point`` from ``origin``."""
    return geodetic_to_ned_m(point.lat_deg, point.lon_deg, point.alt_m, origin)


def geodetic_to_ned_m_many(
    lat_deg: object, lon_deg: object, alt_m: object, origin: GeoPoint
) -> np.ndarray:
    """Vectorised :func:`geodetic_to_ned_m`: arrays of N points -> (N, 3) NED metres."""
    lat = np.atleast_1d(np.asarray(lat_deg, dtype=np.float64))
    lon = np.atleast_1d(np.asarray(lon_deg, dtype=np.float64))
    alt = np.atleast_1d(np.asarray(alt_m, dtype=np.float64))
    if not (lat.shape == lon.shape == alt.shape) or lat.ndim != 1:
        raise ValueError(
            f"lat_deg/lon_deg/alt_m: must be 1-D arrays of one length, got "
            f"{lat.shape}, {lon.shape}, {alt.shape}"
        )
    for name, a in (("lat_deg", lat), ("lon_deg", lon), ("alt_m", alt)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: must be finite")
    if np.any(np.abs(lat) > 90.0):
        raise ValueError("lat_deg: must lie in [-90, 90]")
    if np.any(np.abs(lon) > 180.0):
        raise ValueError("lon_deg: must lie in [-180, 180]")
    n, e, d = pymap3d.geodetic2ned(lat, lon, alt, origin.lat_deg, origin.lon_deg, origin.alt_m)
    return np.stack([np.asarray(n), np.asarray(e), np.asarray(d)], axis=-1).reshape(-1, 3)


def ned_to_geodetic_many(pos_ned_m: object, origin: GeoPoint) -> np.ndarray:
    """Vectorised :func:`ned_to_geodetic`: (N, 3) NED metres -> (N, 3) columns
    lat_deg, lon_deg, alt_m."""
    v = np.asarray(pos_ned_m, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"pos_ned_m: must have shape (N, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("pos_ned_m: must be finite")
    lat, lon, alt = pymap3d.ned2geodetic(
        v[:, 0], v[:, 1], v[:, 2], origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    lon = (np.asarray(lon) + 180.0) % 360.0 - 180.0
    return np.stack([np.asarray(lat), lon, np.asarray(alt)], axis=-1).reshape(-1, 3)


#: ArduPilot's LOCATION_SCALING_FACTOR: metres per degE7 of latitude on a sphere of
#: radius 6378100 m (``Location::get_distance_NE``).
ARDUPILOT_LATLON_TO_M: float = 0.011131884502145034


def ardupilot_flat_ned_m(lat_deg: float, lon_deg: float, alt_m: float, origin: GeoPoint) -> np.ndarray:
    """NED offset (m) as ArduPilot computes it: a flat-earth approximation on a sphere
    of radius 6378100 m, longitude scaled by cos of the mean latitude.

    For *comparing* with ArduPilot's LOCAL_POSITION_NED, never for computing relative
    positions: at latitude -35.4 its north metres are 0.34 % longer than WGS-84's
    (0.2 m over 60 m), because a degree of latitude there is 110.95 km on the
    ellipsoid but 111.32 km on ArduPilot's sphere.
    """
    p = GeoPoint(lat_deg, lon_deg, alt_m)
    dlat_e7 = (p.lat_deg - origin.lat_deg) * 1e7
    dlon_deg = _wrap_lon_deg(p.lon_deg - origin.lon_deg)
    scale = max(math.cos(math.radians(0.5 * (p.lat_deg + origin.lat_deg))), 0.01)
    return np.array(
        [
            dlat_e7 * ARDUPILOT_LATLON_TO_M,
            dlon_deg * 1e7 * ARDUPILOT_LATLON_TO_M * scale,
            origin.alt_m - p.alt_m,
        ]
    )


# ------------------------------------------------------------- MAVLink scalings


def _to_int32(value: float, scale: float, name: str) -> int:
    x = finite_float(value, name) * scale
    i = int(round(x))
    if not INT32_MIN <= i <= INT32_MAX:
        raise ValueError(f"{name}: {value!r} does not fit a MAVLink int32 after scaling by {scale:g}")
    return i


def _from_int(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: must be an integer, got {value!r}")
    return int(value)


def to_e7(deg: float) -> int:
    """Degrees -> MAVLink degE7 integer (rounded to nearest, ~1.1 cm of latitude)."""
    return _to_int32(deg, 1e7, "deg")


def from_e7(value_e7: int) -> float:
    """MAVLink degE7 integer -> degrees."""
    return _from_int(value_e7, "value_e7") / 1e7


def to_mm(m: float) -> int:
    """Metres -> MAVLink millimetre integer (rounded to nearest)."""
    return _to_int32(m, 1e3, "m")


def from_mm(value_mm: int) -> float:
    """MAVLink millimetre integer -> metres."""
    return _from_int(value_mm, "value_mm") / 1e3


def to_cm(m: float) -> int:
    """Metres (or m/s) -> MAVLink centimetre (cm/s) integer, e.g. GLOBAL_POSITION_INT
    vx/vy/vz. The caller narrows to int16 where the field is int16."""
    return _to_int32(m, 1e2, "m")


def from_cm(value_cm: int) -> float:
    """MAVLink centimetre (cm/s) integer -> metres (m/s)."""
    return _from_int(value_cm, "value_cm") / 1e2


class FastGeodetic:
    """Exact local-NED -> WGS-84 conversion for one origin, in plain floats.

    The same mathematics as :func:`ned_to_geodetic` (tangent plane at the origin,
    via ECEF; Heikkinen's closed-form ECEF -> geodetic), about 30x faster because
    it skips numpy on scalars: simulated telemetry needs one conversion per vehicle
    per tick. Tests pin it to :func:`ned_to_geodetic` to 1 mm.
    """

    _A = 6378137.0
    _F = 1.0 / 298.257223563
    _B = _A * (1.0 - _F)
    _E2 = _F * (2.0 - _F)
    _EP2 = (_A * _A - _B * _B) / (_B * _B)

    def __init__(self, origin: GeoPoint) -> None:
        lat = math.radians(origin.lat_deg)
        lon = math.radians(origin.lon_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        n = self._A / math.sqrt(1.0 - self._E2 * sl * sl)
        h = origin.alt_m
        self._x0 = (n + h) * cl * co
        self._y0 = (n + h) * cl * so
        self._z0 = (n * (1.0 - self._E2) + h) * sl
        # columns: ECEF components of the N, E, D unit vectors
        self._r = (
            (-sl * co, -so, -cl * co),
            (-sl * so, co, -cl * so),
            (cl, 0.0, -sl),
        )

    def to_geodetic(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of local NED (n, e, d) metres."""
        r = self._r
        x = self._x0 + r[0][0] * n + r[0][1] * e + r[0][2] * d
        y = self._y0 + r[1][0] * n + r[1][1] * e + r[1][2] * d
        z = self._z0 + r[2][0] * n + r[2][1] * e + r[2][2] * d
        a, b, e2, ep2 = self._A, self._B, self._E2, self._EP2
        p2 = x * x + y * y
        p = math.sqrt(p2)
        z2 = z * z
        f = 54.0 * b * b * z2
        g = p2 + (1.0 - e2) * z2 - e2 * (a * a - b * b)
        c = e2 * e2 * f * p2 / (g * g * g)
        s = (1.0 + c + math.sqrt(c * c + 2.0 * c)) ** (1.0 / 3.0)
        k = s + 1.0 + 1.0 / s
        pp = f / (3.0 * k * k * g * g)
        q = math.sqrt(1.0 + 2.0 * e2 * e2 * pp)
        r0 = -(pp * e2 * p) / (1.0 + q) + math.sqrt(
            max(0.0, 0.5 * a * a * (1.0 + 1.0 / q) - pp * (1.0 - e2) * z2 / (q * (1.0 + q)) - 0.5 * pp * p2)
        )
        t = p - e2 * r0
        u = math.sqrt(t * t + z2)
        v = math.sqrt(t * t + (1.0 - e2) * z2)
        zz = b * b * z / (a * v)
        alt = u * (1.0 - b * b / (a * v))
        lat = math.degrees(math.atan2(z + ep2 * zz, p))
        lon = math.degrees(math.atan2(y, x))
        return lat, lon, alt
