"""Pure vehicle dynamics of the built-in simulated autopilot.

Everything here is a function of its arguments: no clock, no sockets, no pymavlink.
Time is passed in (``dt_s``), randomness comes only from the ``numpy.random.Generator``
the caller passes, and :func:`step` is the one transition function.

Frames and units
----------------
* Positions are local NED (x north, y east, z down) relative to the vehicle's home,
  in metres. The ground is the plane ``z = 0`` (flat ground at home altitude), so
  altitude above home is ``-z``.
* Velocities are NED metres per second, accelerations NED metres per second squared.
* Angles are radians; yaw is measured clockwise from north (NED heading), in (-pi, pi].
* Speeds limits (``max_speed_mps``, ``min_speed_mps``, ``cruise_speed_mps``) are
  *horizontal* speeds. For a fixed-wing they are air-relative (the speed envelope is an
  aerodynamic one); for a multirotor the limit applies to the commanded ground velocity.
  Vertical speed is bounded separately by ``max_climb_mps`` / ``max_descent_mps``.
  With no wind, air and ground velocity coincide.

See ``docs/sitl_dynamics.md`` for the models, the equations and their limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import Enum

import numpy as np

from fcfca_uav.core.validate import finite_float

__all__ = [
    "PHYSICS_RATE_HZ",
    "PHYSICS_DT_S",
    "GRAVITY_MPS2",
    "MAX_STEP_S",
    "MAX_ABS_POS_M",
    "MAX_ABS_VEL_MPS",
    "MAX_TAKEOFF_ALT_M",
    "RANDOM_DRAWS_PER_SUBSTEP",
    "VehicleType",
    "VehicleLimits",
    "NoiseConfig",
    "CommandKind",
    "Command",
    "VehicleState",
    "initial_state",
    "step",
    "measured_position_ned_m",
    "substeps",
    "periods_per_tick",
    "command_problem",
    "lateral_accel_from_bank_mps2",
    "min_turn_radius_m",
    "horizontal_airspeed_mps",
    "lateral_accel_mps2",
]

#: Fixed integration rate. Telemetry / command rates of the autopilot must divide it.
PHYSICS_RATE_HZ: int = 100
#: One physics period, seconds.
PHYSICS_DT_S: float = 1.0 / PHYSICS_RATE_HZ
#: Standard gravity, m/s^2 (used for bank <-> lateral acceleration and attitude).
GRAVITY_MPS2: float = 9.80665
#: Largest ``dt_s`` one :func:`step` call accepts (a guard against runaway loops).
MAX_STEP_S: float = 3600.0
#: A commanded position component beyond this (m) is absurd: the command is a HOLD.
MAX_ABS_POS_M: float = 1.0e8
#: A commanded velocity component beyond this (m/s) is absurd: the command is a HOLD.
MAX_ABS_VEL_MPS: float = 1.0e5
#: A takeoff altitude above this (m) is absurd: the command is a HOLD.
MAX_TAKEOFF_ALT_M: float = 1.0e5
#: Standard normal draws consumed from the rng per physics period, always, whatever
#: the noise configuration: 2 for the horizontal position-holding deviation, 3 for the
#: gust. This keeps the rng stream aligned however the caller chunks time.
RANDOM_DRAWS_PER_SUBSTEP: int = 5

_SUBSTEP_TOL = 1e-6  # fraction of a physics period treated as rounding noise
_TAKEOFF_REACHED_M = 1.0  # fixed-wing: altitude error below which the climb-out ends
_LOITER_K = 2.0  # vector-field loiter convergence gain (dimensionless)
_LOITER_CW = 1.0  # +1: loiter clockwise seen from above (NED heading increasing)
_MIN_DIR_SPEED_MPS = 0.1  # below this a velocity has no meaningful direction
# The multirotor's stopping profile (sqrt controller) plans with this fraction of the
# acceleration limit, leaving the rest to absorb the velocity loop's lag: with the
# full limit a 15 m/s stop overshoots by about a metre.
_SHAPING_ACCEL_FRACTION = 0.5


# --------------------------------------------------------------------------- helpers


def _wrap_pi(a: float) -> float:
    """Wrap an angle (rad) into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _sqrt_ctrl(err: float, k: float, a: float) -> float:
    """Velocity demand for a position error: linear (``k*err``) near the target and a
    constant-deceleration ``sqrt(2 a d)`` profile far from it (ArduPilot's
    ``sqrt_controller``), so the demanded speed can always be shed at acceleration
    ``a``. Continuous with continuous slope at ``|err| = a/k^2``."""
    lin = a / (k * k)
    ae = abs(err)
    if ae <= lin:
        return k * err
    v = math.sqrt(2.0 * a * (ae - 0.5 * lin))
    return v if err > 0 else -v


def _sqrt_ctrl_2d(ex: float, ey: float, k: float, a: float) -> tuple[float, float]:
    d = math.hypot(ex, ey)
    if d <= 0.0:
        return 0.0, 0.0
    v = _sqrt_ctrl(d, k, a)
    return v * ex / d, v * ey / d


def _limit_norm_2d(x: float, y: float, n_max: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n > n_max and n > 0.0:
        s = n_max / n
        return x * s, y * s
    return x, y


def lateral_accel_from_bank_mps2(bank_rad: float) -> float:
    """Lateral acceleration (m/s^2) of a coordinated level turn at bank angle
    ``bank_rad``: ``g * tan(bank)``."""
    return GRAVITY_MPS2 * math.tan(bank_rad)


def _ro(a: object, name: str, allow_none: bool = False) -> np.ndarray | None:
    """A read-only float64 copy of a 3-vector; ValueError naming ``name``."""
    if a is None:
        if allow_none:
            return None
        raise ValueError(f"{name}: must be a 3-vector, got None")
    try:
        arr = np.array(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: must be a numeric 3-vector ({exc})") from None
    if arr.shape != (3,):
        raise ValueError(f"{name}: must have shape (3,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


# --------------------------------------------------------------------- configuration


class VehicleType(str, Enum):
    MULTIROTOR = "multirotor"
    FIXED_WING = "fixed-wing"


@dataclass(frozen=True)
class VehicleLimits:
    """Performance limits and controller tuning of one simulated vehicle.

    Speeds are horizontal (m/s): air-relative for a fixed-wing, commanded ground speed
    for a multirotor. ``max_lateral_accel_mps2`` bounds the acceleration perpendicular
    to the horizontal velocity (a fixed-wing's bank limit, see
    :func:`lateral_accel_from_bank_mps2`); ``max_accel_mps2`` bounds it along the
    velocity. ``max_turn_rate_rad_s`` is the fixed-wing heading-rate limit and the
    multirotor yaw-rate limit. The gains (1/s) are the autopilot's loop gains; the
    factories set values that suit each vehicle class.
    """

    vehicle_type: VehicleType
    max_speed_mps: float
    min_speed_mps: float
    cruise_speed_mps: float
    max_accel_mps2: float
    max_climb_mps: float
    max_descent_mps: float
    max_lateral_accel_mps2: float
    max_turn_rate_rad_s: float
    loiter_radius_m: float
    pos_gain_1_s: float = 1.0  # position error -> velocity demand (fixed-wing: track)
    vel_gain_1_s: float = 4.0  # velocity error -> acceleration (fixed-wing: vertical)
    heading_gain_1_s: float = 1.0  # heading/yaw error -> turn/yaw rate
    speed_gain_1_s: float = 0.5  # fixed-wing airspeed error -> along-track accel
    alt_gain_1_s: float = 1.0  # altitude error -> climb-rate demand
    land_speed_mps: float = 0.5  # descent rate below land_slow_alt_m during LAND
    land_slow_alt_m: float = 10.0

    def __post_init__(self) -> None:
        try:
            vt = VehicleType(self.vehicle_type)
        except ValueError:
            raise ValueError(
                f"vehicle_type: must be one of {[v.value for v in VehicleType]}, "
                f"got {self.vehicle_type!r}"
            ) from None
        object.__setattr__(self, "vehicle_type", vt)
        for f in fields(self):
            if f.name == "vehicle_type":
                continue
            object.__setattr__(self, f.name, finite_float(getattr(self, f.name), f.name))
        positive = [f.name for f in fields(self) if f.name not in ("vehicle_type", "min_speed_mps")]
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("pos_gain_1_s", "vel_gain_1_s", "heading_gain_1_s", "speed_gain_1_s", "alt_gain_1_s"):
            if getattr(self, name) * PHYSICS_DT_S >= 1.0:
                raise ValueError(
                    f"{name}: must be < {PHYSICS_RATE_HZ} 1/s for the {PHYSICS_RATE_HZ} Hz "
                    f"integration to stay stable, got {getattr(self, name)!r}"
                )
        if vt is VehicleType.MULTIROTOR:
            if self.min_speed_mps != 0.0:
                raise ValueError(
                    f"min_speed_mps: must be 0 for a multirotor, got {self.min_speed_mps!r}"
                )
        elif self.min_speed_mps <= 0.0:
            raise ValueError(
                f"min_speed_mps: a fixed-wing needs a minimum airspeed > 0, "
                f"got {self.min_speed_mps!r}"
            )
        if not self.min_speed_mps <= self.cruise_speed_mps <= self.max_speed_mps:
            raise ValueError(
                "cruise_speed_mps: must lie in [min_speed_mps, max_speed_mps], got "
                f"{self.cruise_speed_mps!r} outside "
                f"[{self.min_speed_mps!r}, {self.max_speed_mps!r}]"
            )
        if vt is VehicleType.FIXED_WING:
            r_min = min_turn_radius_m(self, self.cruise_speed_mps)
            if self.loiter_radius_m < r_min:
                raise ValueError(
                    f"loiter_radius_m: {self.loiter_radius_m!r} m is tighter than the "
                    f"minimum turn radius {r_min:.1f} m at cruise speed "
                    "(cruise^2 / lateral accel, or cruise / turn rate)"
                )

    @classmethod
    def _build(cls, base: dict, overrides: dict) -> "VehicleLimits":
        unknown = set(overrides) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"{sorted(unknown)[0]}: unknown VehicleLimits field")
        return cls(**{**base, **overrides})

    @classmethod
    def multirotor(cls, **overrides: object) -> "VehicleLimits":
        """A typical small quadcopter (ArduCopter-like defaults): 10 m/s cruise,
        15 m/s max, 5 m/s^2, climbs at 3 m/s, descends at 2 m/s."""
        return cls._build(
            dict(
                vehicle_type=VehicleType.MULTIROTOR,
                max_speed_mps=15.0,
                min_speed_mps=0.0,
                cruise_speed_mps=10.0,
                max_accel_mps2=5.0,
                max_climb_mps=3.0,
                max_descent_mps=2.0,
                max_lateral_accel_mps2=5.0,
                max_turn_rate_rad_s=math.radians(90.0),
                loiter_radius_m=5.0,
                pos_gain_1_s=1.0,
                vel_gain_1_s=4.0,
                heading_gain_1_s=2.0,
                alt_gain_1_s=1.0,
                land_speed_mps=0.5,
                land_slow_alt_m=10.0,
            ),
            overrides,
        )

    @classmethod
    def fixed_wing(cls, **overrides: object) -> "VehicleLimits":
        """A small fixed-wing UAV like the paper's outfield UAVs: cruise 27.5 m/s,
        airspeed envelope [18, 35] m/s, 45 deg bank limit (g*tan 45 = 9.8 m/s^2),
        loiter radius 120 m."""
        return cls._build(
            dict(
                vehicle_type=VehicleType.FIXED_WING,
                max_speed_mps=35.0,
                min_speed_mps=18.0,
                cruise_speed_mps=27.5,
                max_accel_mps2=3.0,
                max_climb_mps=5.0,
                max_descent_mps=5.0,
                max_lateral_accel_mps2=lateral_accel_from_bank_mps2(math.radians(45.0)),
                max_turn_rate_rad_s=math.radians(30.0),
                loiter_radius_m=120.0,
                pos_gain_1_s=0.25,
                vel_gain_1_s=2.0,
                heading_gain_1_s=1.0,
                speed_gain_1_s=0.5,
                alt_gain_1_s=0.5,
                land_speed_mps=1.0,
                land_slow_alt_m=10.0,
            ),
            overrides,
        )

    @classmethod
    def supersonic_missile(cls, **overrides: object) -> "VehicleLimits":
        """The paper's supersonic missiles: ~1020 m/s cruise (the issue's "Mach 3";
        see docs for the speed-of-sound caveat), a narrow [950, 1100] m/s envelope,
        4 g lateral overload (minimum turn radius about 26.5 km at cruise)."""
        return cls._build(
            dict(
                vehicle_type=VehicleType.FIXED_WING,
                max_speed_mps=1100.0,
                min_speed_mps=950.0,
                cruise_speed_mps=1020.0,
                max_accel_mps2=10.0,
                max_climb_mps=100.0,
                max_descent_mps=100.0,
                max_lateral_accel_mps2=4.0 * GRAVITY_MPS2,
                max_turn_rate_rad_s=0.1,
                loiter_radius_m=30000.0,
                pos_gain_1_s=0.1,
                vel_gain_1_s=1.0,
                heading_gain_1_s=0.5,
                speed_gain_1_s=0.5,
                alt_gain_1_s=0.2,
                land_speed_mps=10.0,
                land_slow_alt_m=100.0,
            ),
            overrides,
        )


def min_turn_radius_m(limits: VehicleLimits, speed_mps: float) -> float:
    """Tightest level-turn radius (m) at horizontal airspeed ``speed_mps``:
    ``max(v^2 / a_lat, v / turn_rate)``."""
    v = abs(speed_mps)
    return max(v * v / limits.max_lateral_accel_mps2, v / limits.max_turn_rate_rad_s)


@dataclass(frozen=True)
class NoiseConfig:
    """Disturbances and sensor noise (all randomness comes from the rng given to
    :func:`step` / :func:`measured_position_ned_m`).

    * ``position_sigma_m``: the paper's Lemma 1 sigma_i, the standard deviation of the
      position-holding deviation, *per horizontal axis* (north and east independently),
      so that the deviation projected on any horizontal line of sight - and hence the
      fluctuation of a distance to another vehicle - has std sigma_i, and two vehicles'
      relative distance has std sqrt(sigma_i^2 + sigma_j^2) = sigma_ij (eq. (1)).
    * ``position_tau_s``: its correlation time (Ornstein-Uhlenbeck), seconds.
    * ``wind_ned_mps``: constant wind, NED m/s (air moves with this velocity).
    * ``gust_sigma_mps`` / ``gust_tau_s``: OU gust added to the wind, per axis.
    * ``gps_sigma_m``: white noise on the *reported* position, per axis (not on truth).
    """

    position_sigma_m: float = 0.0
    position_tau_s: float = 5.0
    wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma_mps: float = 0.0
    gust_tau_s: float = 3.0
    gps_sigma_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("position_sigma_m", "gust_sigma_mps", "gps_sigma_m"):
            v = finite_float(getattr(self, name), name)
            if v < 0.0:
                raise ValueError(f"{name}: must be >= 0, got {v!r}")
            object.__setattr__(self, name, v)
        for name in ("position_tau_s", "gust_tau_s"):
            v = finite_float(getattr(self, name), name)
            if v <= 0.0:
                raise ValueError(f"{name}: must be > 0, got {v!r}")
            object.__setattr__(self, name, v)
        w = self.wind_ned_mps
        try:
            wt = tuple(finite_float(c, "wind_ned_mps") for c in w)  # type: ignore[union-attr]
        except TypeError:
            raise ValueError(f"wind_ned_mps: must be a 3-tuple of numbers, got {w!r}") from None
        if len(wt) != 3:
            raise ValueError(f"wind_ned_mps: must have 3 components, got {len(wt)}")
        object.__setattr__(self, "wind_ned_mps", wt)


# ------------------------------------------------------------------------- commands


class CommandKind(str, Enum):
    IDLE = "idle"
    TAKEOFF = "takeoff"
    HOLD = "hold"
    GOTO = "goto"
    LAND = "land"


def _opt_vec(v: object, name: str) -> tuple[float, float, float] | None:
    if v is None:
        return None
    try:
        t = tuple(float(c) for c in v)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be None or a 3-vector of numbers, got {v!r}") from None
    if len(t) != 3:
        raise ValueError(f"{name}: must have 3 components, got {len(t)}")
    return t  # type: ignore[return-value]


@dataclass(frozen=True)
class Command:
    """What the autopilot is asked to do.

    * ``pos_ned_m``: GOTO target, local NED m (None = not given, for the whole vector).
    * ``vel_ned_mps``: GOTO velocity, NED m/s: a feed-forward when ``pos_ned_m`` is
      given, a pure velocity command when it is not.
    * ``yaw_rad``: multirotor yaw target (a fixed-wing's yaw follows its velocity).
    * ``takeoff_alt_m``: TAKEOFF altitude above home, metres, positive up.

    Construction checks the structure (kinds, vector lengths) but deliberately admits
    non-finite or absurd numbers: :func:`step` flies such a command as HOLD
    (:func:`command_problem` says why), so the dynamics stay robust whatever arrives.
    """

    kind: CommandKind
    pos_ned_m: tuple[float, float, float] | None = None
    vel_ned_mps: tuple[float, float, float] | None = None
    yaw_rad: float | None = None
    takeoff_alt_m: float | None = None

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "kind", CommandKind(self.kind))
        except ValueError:
            raise ValueError(
                f"kind: must be one of {[k.value for k in CommandKind]}, got {self.kind!r}"
            ) from None
        object.__setattr__(self, "pos_ned_m", _opt_vec(self.pos_ned_m, "pos_ned_m"))
        object.__setattr__(self, "vel_ned_mps", _opt_vec(self.vel_ned_mps, "vel_ned_mps"))
        for name in ("yaw_rad", "takeoff_alt_m"):
            v = getattr(self, name)
            if v is not None:
                if isinstance(v, bool):
                    raise ValueError(f"{name}: must be None or a number, got {v!r}")
                try:
                    object.__setattr__(self, name, float(v))
                except (TypeError, ValueError):
                    raise ValueError(f"{name}: must be None or a number, got {v!r}") from None

    # Convenience constructors -------------------------------------------------
    @classmethod
    def idle(cls) -> "Command":
        return cls(CommandKind.IDLE)

    @classmethod
    def hold(cls) -> "Command":
        return cls(CommandKind.HOLD)

    @classmethod
    def land(cls) -> "Command":
        return cls(CommandKind.LAND)

    @classmethod
    def takeoff(cls, alt_m: float) -> "Command":
        return cls(CommandKind.TAKEOFF, takeoff_alt_m=alt_m)

    @classmethod
    def goto(
        cls,
        pos_ned_m: object = None,
        vel_ned_mps: object = None,
        yaw_rad: float | None = None,
    ) -> "Command":
        return cls(CommandKind.GOTO, pos_ned_m=pos_ned_m, vel_ned_mps=vel_ned_mps, yaw_rad=yaw_rad)  # type: ignore[arg-type]


def command_problem(command: Command) -> str | None:
    """Why ``command`` cannot be flown as given (then :func:`step` flies HOLD), or None.

    Rejected: any non-finite number; a position component beyond MAX_ABS_POS_M; a
    velocity component beyond MAX_ABS_VEL_MPS; GOTO with neither position nor velocity;
    TAKEOFF without an altitude, or with one <= 0 or beyond MAX_TAKEOFF_ALT_M.
    """
    if command.yaw_rad is not None and not math.isfinite(command.yaw_rad):
        return "yaw_rad: not finite"
    if command.kind is CommandKind.GOTO:
        if command.pos_ned_m is None and command.vel_ned_mps is None:
            return "GOTO needs pos_ned_m or vel_ned_mps"
        if command.pos_ned_m is not None:
            if not all(math.isfinite(c) for c in command.pos_ned_m):
                return "pos_ned_m: not finite"
            if any(abs(c) > MAX_ABS_POS_M for c in command.pos_ned_m):
                return f"pos_ned_m: beyond {MAX_ABS_POS_M:g} m"
        if command.vel_ned_mps is not None:
            if not all(math.isfinite(c) for c in command.vel_ned_mps):
                return "vel_ned_mps: not finite"
            if any(abs(c) > MAX_ABS_VEL_MPS for c in command.vel_ned_mps):
                return f"vel_ned_mps: beyond {MAX_ABS_VEL_MPS:g} m/s"
    if command.kind is CommandKind.TAKEOFF:
        alt = command.takeoff_alt_m
        if alt is None:
            return "TAKEOFF needs takeoff_alt_m"
        if not math.isfinite(alt):
            return "takeoff_alt_m: not finite"
        if not 0.0 < alt <= MAX_TAKEOFF_ALT_M:
            return f"takeoff_alt_m: must lie in (0, {MAX_TAKEOFF_ALT_M:g}] m"
    return None


_HOLD = Command(CommandKind.HOLD)


# ---------------------------------------------------------------------------- state


@dataclass(frozen=True)
class VehicleState:
    """Truth state of one vehicle at time ``t_s`` (seconds of simulation time).

    Vectors are read-only float64 arrays of shape (3,) (copied on construction, so a
    state never changes under you): local NED relative to the vehicle's home.

    * ``pos_ned_m``: true position, m. It is ``nominal_pos_ned_m + disturbance_ned_m``:
      the position the autopilot's controller holds plus the position-holding deviation.
    * ``vel_ned_mps``: ground velocity of the controlled motion, m/s (the OU deviation
      is a position effect and is not differentiated into it).
    * ``accel_ned_mps2``: last acceleration the airframe applied (air-relative, i.e.
      excluding gust changes), m/s^2: for overload telemetry.
    * ``yaw_rad``, ``roll_rad``, ``pitch_rad``: attitude (FRD body, NED reference).
      Fixed-wing yaw is the heading of the air velocity.
    * ``on_ground``: resting on (or rolling along) the ground plane z = 0.
    * ``disturbance_ned_m``: OU position-holding deviation (horizontal; z is 0), m.
    * ``hold_center_ned_m``: where HOLD / GOTO / TAKEOFF / LAND is anchored
      (fixed-wing loiter centre, multirotor hover point), or None.
    * ``mode``: the command kind actually being flown (an invalid command is HOLD,
      IDLE in the air is HOLD).
    * ``gust_ned_mps``: the OU gust state, m/s.
    * ``nominal_pos_ned_m`` / ``air_vel_ned_mps``: controller position and
      air-relative velocity. Optional on construction (derived from ``pos_ned_m`` and
      ``vel_ned_mps``); :func:`step` keeps them so that chunking time does not
      introduce rounding. If a caller replaces ``pos_ned_m`` or ``vel_ned_mps``
      (e.g. ``dataclasses.replace``), step notices the mismatch and rederives them.
    """

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    accel_ned_mps2: np.ndarray
    yaw_rad: float
    roll_rad: float
    pitch_rad: float
    on_ground: bool
    disturbance_ned_m: np.ndarray
    hold_center_ned_m: np.ndarray | None
    mode: CommandKind = CommandKind.IDLE
    gust_ned_mps: np.ndarray | None = None
    nominal_pos_ned_m: np.ndarray | None = None
    air_vel_ned_mps: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("t_s", "yaw_rad", "roll_rad", "pitch_rad"):
            object.__setattr__(self, name, finite_float(getattr(self, name), name))
        if not isinstance(self.on_ground, (bool, np.bool_)):
            raise ValueError(f"on_ground: must be a bool, got {self.on_ground!r}")
        object.__setattr__(self, "on_ground", bool(self.on_ground))
        for name in ("pos_ned_m", "vel_ned_mps", "accel_ned_mps2", "disturbance_ned_m"):
            object.__setattr__(self, name, _ro(getattr(self, name), name))
        object.__setattr__(
            self, "hold_center_ned_m", _ro(self.hold_center_ned_m, "hold_center_ned_m", True)
        )
        try:
            object.__setattr__(self, "mode", CommandKind(self.mode))
        except ValueError:
            raise ValueError(f"mode: must be a CommandKind, got {self.mode!r}") from None
        g = self.gust_ned_mps if self.gust_ned_mps is not None else (0.0, 0.0, 0.0)
        object.__setattr__(self, "gust_ned_mps", _ro(g, "gust_ned_mps"))
        n = self.nominal_pos_ned_m
        object.__setattr__(
            self,
            "nominal_pos_ned_m",
            _ro(self.pos_ned_m - self.disturbance_ned_m if n is None else n, "nominal_pos_ned_m"),
        )
        object.__setattr__(
            self, "air_vel_ned_mps", _ro(self.air_vel_ned_mps, "air_vel_ned_mps", True)
        )

    @property
    def alt_m(self) -> float:
        """Altitude above home, m (positive up)."""
        return -float(self.pos_ned_m[2])


def initial_state(
    limits: VehicleLimits,
    pos_ned_m: object = (0.0, 0.0, 0.0),
    vel_ned_mps: object = None,
    yaw_rad: float = 0.0,
    airborne: bool = False,
    t_s: float = 0.0,
) -> VehicleState:
    """A starting state.

    On the ground (``airborne=False``): ``pos_ned_m`` must have z = 0 and the vehicle
    is at rest (a non-zero ``vel_ned_mps`` is a ValueError). Airborne: z < 0; a
    multirotor's velocity defaults to zero (hover); a fixed-wing's defaults to cruise
    speed along ``yaw_rad``, and a given one must have horizontal speed in
    [min_speed_mps, max_speed_mps] (its heading then sets the yaw). The
    position-holding deviation starts at zero.
    """
    pos = _ro(pos_ned_m, "pos_ned_m")
    yaw = _wrap_pi(finite_float(yaw_rad, "yaw_rad"))
    fw = limits.vehicle_type is VehicleType.FIXED_WING
    if not airborne:
        if pos[2] != 0.0:
            raise ValueError(f"pos_ned_m: a vehicle on the ground has z = 0, got z = {pos[2]!r}")
        if vel_ned_mps is not None and np.any(_ro(vel_ned_mps, "vel_ned_mps") != 0.0):
            raise ValueError("vel_ned_mps: a vehicle on the ground starts at rest")
        vel = np.zeros(3)
    else:
        if not pos[2] < 0.0:
            raise ValueError(f"pos_ned_m: an airborne vehicle has z < 0, got z = {pos[2]!r}")
        if vel_ned_mps is None:
            if fw:
                c = limits.cruise_speed_mps
                vel = np.array([c * math.cos(yaw), c * math.sin(yaw), 0.0])
            else:
                vel = np.zeros(3)
        else:
            vel = _ro(vel_ned_mps, "vel_ned_mps")
            sh = math.hypot(vel[0], vel[1])
            if fw:
                if not limits.min_speed_mps <= sh <= limits.max_speed_mps:
                    raise ValueError(
                        f"vel_ned_mps: an airborne fixed-wing needs horizontal speed in "
                        f"[{limits.min_speed_mps}, {limits.max_speed_mps}] m/s, got {sh:.3f}"
                    )
                yaw = math.atan2(vel[1], vel[0])
            elif sh > limits.max_speed_mps:
                raise ValueError(
                    f"vel_ned_mps: horizontal speed {sh:.3f} m/s exceeds max_speed_mps"
                )
    return VehicleState(
        t_s=finite_float(t_s, "t_s"),
        pos_ned_m=pos,
        vel_ned_mps=vel,
        accel_ned_mps2=np.zeros(3),
        yaw_rad=yaw,
        roll_rad=0.0,
        pitch_rad=0.0,
        on_ground=not airborne,
        disturbance_ned_m=np.zeros(3),
        hold_center_ned_m=None,
        mode=CommandKind.IDLE if not airborne else CommandKind.HOLD,
        nominal_pos_ned_m=pos,
    )


# ------------------------------------------------------------------------ time grid


def substeps(dt_s: float) -> tuple[int, float]:
    """Split ``dt_s`` into whole physics periods and a remainder.

    Returns ``(n, rem_s)``: ``n`` periods of PHYSICS_DT_S then one partial period of
    ``rem_s`` seconds (0.0 if ``dt_s`` is a whole number of periods up to rounding).
    Raises ValueError (naming dt_s) unless 0 < dt_s <= MAX_STEP_S.
    """
    dt = finite_float(dt_s, "dt_s")
    if not 0.0 < dt <= MAX_STEP_S:
        raise ValueError(f"dt_s: must lie in (0, {MAX_STEP_S:g}] s, got {dt!r}")
    x = dt / PHYSICS_DT_S
    n = int(math.floor(x + _SUBSTEP_TOL))
    rem = dt - n * PHYSICS_DT_S
    if rem <= _SUBSTEP_TOL * PHYSICS_DT_S:
        rem = 0.0
    return n, rem


def periods_per_tick(rate_hz: float) -> int:
    """Physics periods per tick of a loop running at ``rate_hz``; ValueError (naming
    rate_hz) unless the rate divides PHYSICS_RATE_HZ exactly."""
    r = finite_float(rate_hz, "rate_hz")
    if r <= 0.0:
        raise ValueError(f"rate_hz: must be > 0, got {r!r}")
    n = PHYSICS_RATE_HZ / r
    if abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise ValueError(f"rate_hz: {r!r} Hz does not divide the physics rate {PHYSICS_RATE_HZ} Hz")
    return int(round(n))


# ----------------------------------------------------------------------- simulation


class _Sim:
    """Mutable working copy of a VehicleState in plain floats (fast inner loop)."""

    __slots__ = (
        "px", "py", "pz",  # nominal position
        "ax", "ay", "az",  # air velocity
        "gx", "gy", "gz",  # gust
        "dx", "dy",  # OU position deviation
        "accx", "accy", "accz",
        "yaw", "roll", "pitch",
        "on_ground", "hc", "mode",
    )


def _unpack(s: VehicleState, noise: NoiseConfig) -> _Sim:
    m = _Sim()
    wx, wy, wz = noise.wind_ned_mps
    g = s.gust_ned_mps
    m.gx, m.gy, m.gz = float(g[0]), float(g[1]), float(g[2])
    d = s.disturbance_ned_m
    m.dx, m.dy = float(d[0]), float(d[1])
    n = s.nominal_pos_ned_m
    p = s.pos_ned_m
    if n[0] + m.dx == p[0] and n[1] + m.dy == p[1] and n[2] == p[2]:
        m.px, m.py, m.pz = float(n[0]), float(n[1]), float(n[2])
    else:  # the caller moved the truth: rederive the controller position
        m.px, m.py, m.pz = float(p[0]) - m.dx, float(p[1]) - m.dy, float(p[2])
    v = s.vel_ned_mps
    a = s.air_vel_ned_mps
    Wx, Wy, Wz = wx + m.gx, wy + m.gy, wz + m.gz
    if a is not None and (a[0] + Wx == v[0] and a[1] + Wy == v[1] and a[2] + Wz == v[2]):
        m.ax, m.ay, m.az = float(a[0]), float(a[1]), float(a[2])
    else:
        m.ax, m.ay, m.az = float(v[0]) - Wx, float(v[1]) - Wy, float(v[2]) - Wz
    acc = s.accel_ned_mps2
    m.accx, m.accy, m.accz = float(acc[0]), float(acc[1]), float(acc[2])
    m.yaw, m.roll, m.pitch = s.yaw_rad, s.roll_rad, s.pitch_rad
    m.on_ground = s.on_ground
    hc = s.hold_center_ned_m
    m.hc = None if hc is None else (float(hc[0]), float(hc[1]), float(hc[2]))
    m.mode = s.mode
    return m


def _pack(m: _Sim, t_s: float, noise: NoiseConfig) -> VehicleState:
    wx, wy, wz = noise.wind_ned_mps
    Wx, Wy, Wz = wx + m.gx, wy + m.gy, wz + m.gz
    vel = (m.ax + Wx, m.ay + Wy, m.az + Wz)
    return VehicleState(
        t_s=t_s,
        pos_ned_m=(m.px + m.dx, m.py + m.dy, m.pz),
        vel_ned_mps=vel,
        accel_ned_mps2=(m.accx, m.accy, m.accz),
        yaw_rad=m.yaw,
        roll_rad=m.roll,
        pitch_rad=m.pitch,
        on_ground=m.on_ground,
        disturbance_ned_m=(m.dx, m.dy, 0.0),
        hold_center_ned_m=m.hc,
        mode=m.mode,
        gust_ned_mps=(m.gx, m.gy, m.gz),
        nominal_pos_ned_m=(m.px, m.py, m.pz),
        air_vel_ned_mps=(m.ax, m.ay, m.az),
    )


def _effective_kind(command: Command, on_ground: bool) -> CommandKind:
    """The mode flown for a (valid) command: IDLE in the air is HOLD."""
    if command.kind is CommandKind.IDLE and not on_ground:
        return CommandKind.HOLD
    return command.kind


def _enter_mode(m: _Sim, kind: CommandKind, cmd: Command, fw: bool) -> None:
    """Set the hold centre when the flown mode changes (or a HOLD lacks one)."""
    if kind is m.mode and not (kind is CommandKind.HOLD and m.hc is None):
        return
    m.mode = kind
    if kind is CommandKind.HOLD:
        m.hc = (m.px, m.py, min(m.pz, 0.0))
    elif kind is CommandKind.TAKEOFF:
        m.hc = None if fw else (m.px, m.py, -float(cmd.takeoff_alt_m))  # type: ignore[arg-type]
    elif kind is CommandKind.LAND:
        m.hc = None if fw else (m.px, m.py, 0.0)
    elif kind is CommandKind.IDLE:
        m.hc = None
    # GOTO: the centre follows the command every substep (see _goto_center)


def _goto_center(m: _Sim, cmd: Command) -> None:
    if cmd.pos_ned_m is None:
        m.hc = None
    else:
        x, y, z = cmd.pos_ned_m
        m.hc = (x, y, min(z, 0.0))


def _touchdown(m: _Sim, Wx: float, Wy: float, Wz: float, roll_out: bool) -> None:
    """Contact with the ground plane: z = 0, vertical motion stops, the deviation is
    absorbed into the controller position (no jump in truth)."""
    m.on_ground = True
    m.pz = 0.0
    m.px += m.dx
    m.py += m.dy
    m.dx = m.dy = 0.0
    if roll_out:  # fixed-wing keeps its ground speed along the heading and rolls out
        vg = math.hypot(m.ax + Wx, m.ay + Wy)
        m.ax = vg * math.cos(m.yaw) - Wx
        m.ay = vg * math.sin(m.yaw) - Wy
    else:
        m.ax, m.ay = -Wx, -Wy
    m.az = -Wz
    m.roll = m.pitch = 0.0


def _substep_multirotor(
    m: _Sim,
    cmd: Command,
    kind: CommandKind,
    h: float,
    W: tuple[float, float, float],
    Wc: tuple[float, float, float],
    L: VehicleLimits,
) -> None:
    """One physics period of the multirotor. ``W`` is the wind now (constant + gust),
    ``Wc`` its constant part; NED m/s."""
    Wx, Wy, Wz = W
    ax0, ay0, az0 = m.ax, m.ay, m.az
    if m.on_ground and kind is not CommandKind.TAKEOFF:
        m.ax, m.ay, m.az = -Wx, -Wy, -Wz  # at rest on the ground
        m.accx = m.accy = m.accz = 0.0
        m.roll = m.pitch = 0.0
        return
    m.on_ground = False
    # Ground-velocity demand --------------------------------------------------
    kp, kz = L.pos_gain_1_s, L.alt_gain_1_s
    a_v = L.max_accel_mps2
    a_h = a_s = _SHAPING_ACCEL_FRACTION * L.max_accel_mps2
    vdx = vdy = vdz = 0.0
    if kind is CommandKind.GOTO:
        _goto_center(m, cmd)
    if kind is CommandKind.GOTO and cmd.pos_ned_m is None:
        vdx, vdy, vdz = cmd.vel_ned_mps  # type: ignore[misc]
    else:
        if kind is CommandKind.TAKEOFF:
            hc = m.hc
            m.hc = (hc[0], hc[1], -float(cmd.takeoff_alt_m))  # type: ignore[index,arg-type]
        tx, ty, tz = m.hc  # type: ignore[misc]
        vdx, vdy = _sqrt_ctrl_2d(tx - m.px, ty - m.py, kp, a_h)
        if kind is CommandKind.LAND:
            alt = -m.pz
            vdz = L.max_descent_mps if alt > L.land_slow_alt_m else min(L.land_speed_mps, L.max_descent_mps)
        else:
            vdz = _sqrt_ctrl(tz - m.pz, kz, a_s)
        if kind is CommandKind.GOTO and cmd.vel_ned_mps is not None:
            fx, fy, fz = cmd.vel_ned_mps
            vdx, vdy, vdz = vdx + fx, vdy + fy, vdz + fz
    vdx, vdy = _limit_norm_2d(vdx, vdy, L.max_speed_mps)
    vdz = _clamp(vdz, -L.max_climb_mps, L.max_descent_mps)
    # Acceleration: velocity loop, then along/lateral and vertical limits --------
    kv = L.vel_gain_1_s
    gx, gy, gz = ax0 + Wx, ay0 + Wy, az0 + Wz  # current ground velocity
    cx, cy, cz = kv * (vdx - gx), kv * (vdy - gy), kv * (vdz - gz)
    sp = math.hypot(ax0, ay0)
    if sp > _MIN_DIR_SPEED_MPS:
        ux, uy = ax0 / sp, ay0 / sp
        along = _clamp(cx * ux + cy * uy, -L.max_accel_mps2, L.max_accel_mps2)
        lx, ly = cx - (cx * ux + cy * uy) * ux, cy - (cx * ux + cy * uy) * uy
        lx, ly = _limit_norm_2d(lx, ly, L.max_lateral_accel_mps2)
        cx, cy = along * ux + lx, along * uy + ly
    else:
        cx, cy = _limit_norm_2d(cx, cy, min(L.max_accel_mps2, L.max_lateral_accel_mps2))
    cz = _clamp(cz, -a_v, a_v)
    # The controlled velocity (ground velocity without the gust: air + constant
    # wind) is held inside the speed limits; the velocity loop alone could exceed
    # them by a second-order sliver while turning at full speed. Gusts add on top:
    # the limits bound what the autopilot commands, not what the air does to it.
    ux0, uy0, uz0 = ax0 + Wc[0], ay0 + Wc[1], az0 + Wc[2]
    nx, ny = _limit_norm_2d(ux0 + cx * h, uy0 + cy * h, L.max_speed_mps)
    nz = _clamp(uz0 + cz * h, -L.max_climb_mps, L.max_descent_mps)
    cx, cy, cz = (nx - ux0) / h, (ny - uy0) / h, (nz - uz0) / h
    m.ax, m.ay, m.az = nx - Wc[0], ny - Wc[1], nz - Wc[2]
    m.accx, m.accy, m.accz = cx, cy, cz
    # Yaw -----------------------------------------------------------------------
    if cmd.yaw_rad is not None:
        r = _clamp(L.heading_gain_1_s * _wrap_pi(cmd.yaw_rad - m.yaw), -L.max_turn_rate_rad_s, L.max_turn_rate_rad_s)
        m.yaw = _wrap_pi(m.yaw + r * h)
    # Attitude from the horizontal acceleration (tilt to accelerate) -----------
    cy_, sy_ = math.cos(m.yaw), math.sin(m.yaw)
    fwd, right = cx * cy_ + cy * sy_, -cx * sy_ + cy * cy_
    m.pitch = -math.atan2(fwd, GRAVITY_MPS2)
    m.roll = math.atan2(right, GRAVITY_MPS2)


def _loiter_course(m: _Sim, cx: float, cy: float, R: float) -> tuple[float, float]:
    """Vector-field loiter (Nelson et al. 2007) around (cx, cy), radius R: the desired
    ground course (rad) and the distance to the centre (m). Far away the course points
    at the centre; on the circle it is the clockwise tangent."""
    ex, ey = m.px - cx, m.py - cy
    d = math.hypot(ex, ey)
    gamma = math.atan2(ey, ex)
    return gamma + _LOITER_CW * (0.5 * math.pi + math.atan(_LOITER_K * (d - R) / R)), d


def _crab(chi: float, va: float, wx: float, wy: float) -> tuple[float, float]:
    """Air heading that makes good ground course ``chi`` at airspeed ``va`` in wind
    (wx, wy), and the resulting ground speed. A crosswind stronger than the airspeed
    cannot be crabbed: then the heading is the course."""
    c, s = math.cos(chi), math.sin(chi)
    w_perp = -wx * s + wy * c
    if abs(w_perp) >= va:
        return chi, va + wx * c + wy * s
    psi = chi - math.asin(w_perp / va)
    return psi, va * math.cos(psi - chi) + wx * c + wy * s


def _substep_fixed_wing(
    m: _Sim,
    cmd: Command,
    kind: CommandKind,
    h: float,
    W: tuple[float, float, float],
    Wc: tuple[float, float, float],
    L: VehicleLimits,
) -> None:
    """One physics period of the fixed-wing. ``W`` is the wind now (constant + gust),
    ``Wc`` its constant part; NED m/s."""
    Wx, Wy, Wz = W
    ax0, ay0, az0 = m.ax, m.ay, m.az
    vmin, vmax = L.min_speed_mps, L.max_speed_mps
    if m.on_ground:
        vg = math.hypot(ax0 + Wx, ay0 + Wy)  # ground speed along the heading
        if kind is CommandKind.TAKEOFF:
            a = L.max_accel_mps2
        else:
            a = -min(L.max_accel_mps2, vg / h)  # roll out to rest
        vg2 = max(vg + a * h, 0.0)
        c, s = math.cos(m.yaw), math.sin(m.yaw)
        m.ax, m.ay, m.az = vg2 * c - Wx, vg2 * s - Wy, -Wz
        m.accx, m.accy, m.accz = a * c, a * s, 0.0
        m.roll = m.pitch = 0.0
        if not (kind is CommandKind.TAKEOFF and vg2 >= vmin):
            return
        m.on_ground = False  # rotate: airborne from the next substep on, at >= vmin
        m.ax, m.ay = max(vg2 - Wx * c - Wy * s, vmin) * c, max(vg2 - Wx * c - Wy * s, vmin) * s
        return
    V = _clamp(math.hypot(ax0, ay0), vmin, vmax)
    psi = m.yaw
    # Guidance gives one of: a ground-velocity demand (vgx, vgy); a ground course to
    # make good at cruise airspeed (loiter); or "keep the heading at s_keep".
    vgx = vgy = None
    course = None
    s_keep = L.cruise_speed_mps
    omega_ff = 0.0
    vz_d = 0.0
    kz, a_v = L.alt_gain_1_s, L.max_lateral_accel_mps2
    R = L.loiter_radius_m
    if kind is CommandKind.GOTO:
        _goto_center(m, cmd)
    if kind is CommandKind.GOTO and cmd.pos_ned_m is None:
        vgx, vgy, vz_d = cmd.vel_ned_mps  # type: ignore[misc]
    elif kind is CommandKind.LAND:
        s_keep = vmin
        alt = -m.pz
        vz_d = L.max_descent_mps if alt > L.land_slow_alt_m else min(L.land_speed_mps, L.max_descent_mps)
    elif kind is CommandKind.TAKEOFF and m.hc is None:
        zt = -float(cmd.takeoff_alt_m)  # type: ignore[arg-type]
        vz_d = _sqrt_ctrl(zt - m.pz, kz, a_v)
        if abs(zt - m.pz) < _TAKEOFF_REACHED_M:
            m.hc = (m.px, m.py, zt)  # climb-out done: loiter around here
    else:
        if kind is CommandKind.TAKEOFF:
            hc = m.hc
            m.hc = (hc[0], hc[1], -float(cmd.takeoff_alt_m))  # type: ignore[index,arg-type]
        tx, ty, tz = m.hc  # type: ignore[misc]
        vz_d = _sqrt_ctrl(tz - m.pz, kz, a_v)
        ff = cmd.vel_ned_mps if kind is CommandKind.GOTO else None
        if ff is not None and math.hypot(ff[0], ff[1]) >= vmin:
            # formation tracking: feed-forward plus a bounded correction
            corr_x, corr_y = _sqrt_ctrl_2d(tx - m.px, ty - m.py, L.pos_gain_1_s, 0.5 * L.max_lateral_accel_mps2)
            vgx, vgy = ff[0] + corr_x, ff[1] + corr_y
            vz_d += ff[2]
        else:
            course, dist = _loiter_course(m, tx, ty, R)
    # Wind triangle -------------------------------------------------------------
    if course is not None:  # hold cruise airspeed, crab to make good the course
        s_des = L.cruise_speed_mps
        chi, vg = _crab(course, s_des, Wx, Wy)
        if dist < 2.0 * R:  # turn-rate feed-forward of flying the circle
            omega_ff = _LOITER_CW * max(vg, 0.0) / max(dist, R)
    elif vgx is not None:  # velocity demand: air velocity = ground demand - wind
        adx, ady = vgx - Wx, vgy - Wy
        sd = math.hypot(adx, ady)
        chi = math.atan2(ady, adx) if sd > 1e-9 else psi
        s_des = _clamp(sd, vmin, vmax)
    else:
        chi, s_des = psi, _clamp(s_keep, vmin, vmax)
    # Speed (along-track) -----------------------------------------------------
    dv = _clamp(L.speed_gain_1_s * (s_des - V), -L.max_accel_mps2, L.max_accel_mps2)
    V2 = _clamp(V + dv * h, vmin, vmax)
    # Heading: rate bounded by the turn-rate and lateral-acceleration limits ---
    # (max(V, V2): the lateral acceleration stays bounded also over the chord of a
    # decelerating period.)
    om_max = min(L.max_turn_rate_rad_s, L.max_lateral_accel_mps2 / max(V, V2))
    om = _clamp(L.heading_gain_1_s * _wrap_pi(chi - psi) + omega_ff, -om_max, om_max)
    psi2 = _wrap_pi(psi + om * h)
    # Vertical ------------------------------------------------------------------
    vz_d = _clamp(vz_d, -L.max_climb_mps, L.max_descent_mps)
    azc = _clamp(L.vel_gain_1_s * ((vz_d - Wz) - az0), -a_v, a_v)
    az2 = az0 + azc * h
    c2, s2 = math.cos(psi2), math.sin(psi2)
    m.ax, m.ay, m.az = V2 * c2, V2 * s2, az2
    # applied acceleration: along-track dV/dt plus lateral V*omega (exact, not a chord)
    a_al, a_lat = (V2 - V) / h, V2 * om
    m.accx, m.accy, m.accz = a_al * c2 - a_lat * s2, a_al * s2 + a_lat * c2, azc
    m.yaw = psi2
    m.roll = math.atan2(V2 * om, GRAVITY_MPS2)
    m.pitch = math.atan2(-az2, V2)


def step(
    state: VehicleState,
    command: Command,
    dt_s: float,
    rng: np.random.Generator,
    limits: VehicleLimits,
    noise: NoiseConfig,
) -> VehicleState:
    """Advance ``state`` by ``dt_s`` seconds under ``command``: THE transition function.

    Integrates at PHYSICS_RATE_HZ: ``dt_s`` is split by :func:`substeps` into whole
    physics periods (plus one partial period for any remainder). Each period consumes
    exactly RANDOM_DRAWS_PER_SUBSTEP standard normals from ``rng`` (also when the noise
    is off), so stepping 10 x 0.01 s or 1 x 0.1 s gives bit-identical results from the
    same rng state. Deterministic given the rng state. A command that
    :func:`command_problem` rejects is flown as HOLD; IDLE in the air is HOLD.
    Raises ValueError (naming dt_s) unless 0 < dt_s <= MAX_STEP_S.
    """
    n, rem = substeps(dt_s)
    if command_problem(command) is not None:
        command = _HOLD  # the whole command is dropped, yaw included
    fw = limits.vehicle_type is VehicleType.FIXED_WING
    m = _unpack(state, noise)
    wx, wy, wz = noise.wind_ned_mps
    sub = _substep_fixed_wing if fw else _substep_multirotor
    for i in range(n + (1 if rem > 0.0 else 0)):
        h = PHYSICS_DT_S if i < n else rem
        xi = rng.standard_normal(RANDOM_DRAWS_PER_SUBSTEP).tolist()
        # Gust: exact OU discretisation, per axis.
        eg = math.exp(-h / noise.gust_tau_s)
        sg = noise.gust_sigma_mps * math.sqrt(max(0.0, 1.0 - eg * eg))
        m.gx, m.gy, m.gz = m.gx * eg + sg * xi[2], m.gy * eg + sg * xi[3], m.gz * eg + sg * xi[4]
        W = (wx + m.gx, wy + m.gy, wz + m.gz)
        kind = _effective_kind(command, m.on_ground)
        _enter_mode(m, kind, command, fw)
        was_ground = m.on_ground
        ax0, ay0, az0 = m.ax, m.ay, m.az
        sub(m, command, kind, h, W, noise.wind_ned_mps, limits)
        if was_ground and m.on_ground:
            if fw:  # ground roll along the heading
                m.px += 0.5 * ((ax0 + m.ax) + 2 * W[0]) * h
                m.py += 0.5 * ((ay0 + m.ay) + 2 * W[1]) * h
            continue
        # Trapezoidal position update with the ground velocity of this period.
        m.px += (0.5 * (ax0 + m.ax) + W[0]) * h
        m.py += (0.5 * (ay0 + m.ay) + W[1]) * h
        m.pz += (0.5 * (az0 + m.az) + W[2]) * h
        # Position-holding deviation: exact OU discretisation, horizontal axes.
        if not m.on_ground:
            ed = math.exp(-h / noise.position_tau_s)
            sd = noise.position_sigma_m * math.sqrt(max(0.0, 1.0 - ed * ed))
            m.dx, m.dy = m.dx * ed + sd * xi[0], m.dy * ed + sd * xi[1]
        if m.pz > 0.0 or (m.pz == 0.0 and not was_ground):
            _touchdown(m, *W, roll_out=fw)
    t = state.t_s + dt_s
    return _pack(m, t, noise)


def measured_position_ned_m(
    state: VehicleState, rng: np.random.Generator, noise: NoiseConfig
) -> np.ndarray:
    """Reported (GPS-like) position, local NED m: truth plus white noise of std
    ``noise.gps_sigma_m`` per axis. Always consumes 3 standard normals from ``rng``.
    Returns a new writable array."""
    xi = rng.standard_normal(3)
    return np.asarray(state.pos_ned_m, dtype=np.float64) + noise.gps_sigma_m * xi


def horizontal_airspeed_mps(state: VehicleState, noise: NoiseConfig) -> float:
    """Horizontal air-relative speed, m/s."""
    if state.air_vel_ned_mps is not None:
        a = state.air_vel_ned_mps
    else:
        a = state.vel_ned_mps - np.asarray(noise.wind_ned_mps) - state.gust_ned_mps
    return float(math.hypot(a[0], a[1]))


def lateral_accel_mps2(state: VehicleState) -> float:
    """Signed horizontal acceleration perpendicular to the horizontal air velocity
    (positive to the right), m/s^2: the lateral overload times g."""
    a = state.air_vel_ned_mps if state.air_vel_ned_mps is not None else state.vel_ned_mps
    sp = math.hypot(a[0], a[1])
    if sp < _MIN_DIR_SPEED_MPS:
        return float(math.hypot(state.accel_ned_mps2[0], state.accel_ned_mps2[1]))
    ux, uy = a[0] / sp, a[1] / sp
    return float(-state.accel_ned_mps2[0] * uy + state.accel_ned_mps2[1] * ux)
