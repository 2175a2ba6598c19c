"""Scenario files: TOML in, one frozen, fully validated `Scenario` out.

Everything a run needs is checked here, once, before any process starts: a wrong
scenario becomes one `ScenarioError` line naming the dotted field, never a
traceback. Past this module nothing re-checks the scenario.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass, fields, is_dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar, NoReturn

import numpy as np

from protocol.errors import BadInput
from protocol.messages import FEEDFORWARD_MODES, Goal

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

TWO_PI = 2.0 * math.pi
ANGLE_SUM_TOL_RAD = 1e-6
MAX_ROBOTS = 100_000
MAX_TICK_HZ = 10_000.0
MODES = ("lockstep", "realtime")
LOST_POLICIES = ("hold", "remove")
RNG_STREAMS = ("initial", "disturbance", "sensing")
# Rejection sampling gives up after this many consecutive misses for one robot.
MAX_PLACEMENT_ATTEMPTS = 20_000
# The densest packing of equal discs in the plane (hexagonal) covers this fraction.
_DISC_PACKING_DENSITY = math.pi / (2.0 * math.sqrt(3.0))


class ScenarioError(BadInput):
    """A refused scenario: `<file>: <dotted.field>: <what was expected>` on one line."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        super().__init__(f"{source}: {field}: {problem}" if field else f"{source}: {problem}")


# --- the validated scenario ---------------------------------------------------------------

Vec2 = tuple[float, float]
Points = tuple[Vec2, ...]


@dataclass(frozen=True)
class RandomInitial:
    """Uniform in [-hw, hw]^2 around the target's start, by rejection sampling."""

    kind: ClassVar[str] = "random"
    half_width_m: float = 150.0
    min_target_distance_m: float = 10.0
    min_separation_m: float = 5.0


@dataclass(frozen=True)
class PointsInitial:
    """Absolute start positions, already in CCW order around the target's start."""

    kind: ClassVar[str] = "points"
    xy: Points


InitialSpec = RandomInitial | PointsInitial


@dataclass(frozen=True)
class RobotsSpec:
    count: int = 9
    initial: InitialSpec = RandomInitial()
    lost_policy: str = "hold"  # a lost robot's body stays ("hold") or leaves the ring ("remove")


def _ccw_gaps(rel: np.ndarray) -> tuple[np.ndarray, int | None]:
    """CCW angles from point i to i+1 (the last closing to 2π) and the first bad index.

    The order is good when the angles about the origin, starting from point 0,
    increase strictly and stay within one turn; otherwise the index of the first
    point that breaks it is returned (the gaps are then meaningless).
    """
    n = rel.shape[0]
    phi = np.arctan2(rel[:, 1], rel[:, 0])
    steps = np.mod(np.diff(phi), TWO_PI)
    turned = np.cumsum(steps)
    bad = np.flatnonzero((steps <= 0.0) | (turned >= TWO_PI))
    if bad.size:
        return np.empty(0), int(bad[0]) + 1
    closing = TWO_PI - (turned[-1] if n > 1 else 0.0)
    return np.append(steps, closing), None


@dataclass(frozen=True)
class UniformFormation:
    """A circle of one radius, robots equally spaced."""

    kind: ClassVar[str] = "uniform"
    radius_m: float = 100.0

    def slots(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """(R_i, a*_i) for slots 0..count-1."""
        return np.full(count, self.radius_m), np.full(count, TWO_PI / count)


@dataclass(frozen=True)
class SpacingsFormation:
    """Explicit per-slot radii and CCW gaps (a*_i from slot i to slot i+1)."""

    kind: ClassVar[str] = "spacings"
    angles_rad: tuple[float, ...]
    radii_m: tuple[float, ...]

    def slots(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.radii_m, dtype=float), np.array(self.angles_rad, dtype=float)


def spiral_arc_length_m(a_m: float, b_m_per_rad: float, theta_rad: np.ndarray) -> np.ndarray:
    """Arc length of r = a + bθ from θ = 0 to θ, in closed form.

    The textbook form ((r S_r + b² ln(r + S_r)) / 2b, S_r = sqrt(r² + b²)) subtracts two
    huge numbers when b is small; this algebraically equal form has no cancellation
    and is exact at b = 0 (a circle, s = aθ).
    """
    a, b = a_m, b_m_per_rad
    theta = np.asarray(theta_rad, dtype=float)
    r = a + b * theta
    s_r, s_a = np.hypot(r, b), math.hypot(a, b)
    # r S_r - a S_a = (r² - a²)(r² + a² + b²) / (r S_r + a S_a), with r² - a² = bθ(r + a)
    first = theta * (r + a) * (r * r + a * a + b * b) / (2.0 * (r * s_r + a * s_a))
    # b²/(2b) ln((r + S_r)/(a + S_a)), the ratio written as 1 + x for log1p
    x = (b * theta + (r * r - a * a) / (s_r + s_a)) / (a + s_a)
    return first + 0.5 * b * np.log1p(x)


@dataclass(frozen=True)
class SpiralFormation:
    """Archimedean spiral r = a + bθ, slots at equal arc length over one turn."""

    kind: ClassVar[str] = "spiral"
    a_m: float
    b_m_per_rad: float

    def slot_angles_rad(self, count: int) -> np.ndarray:
        """θ_i in [0, 2π), θ_0 = 0, equally spaced in arc length (vectorised bisection)."""
        total = float(spiral_arc_length_m(self.a_m, self.b_m_per_rad, np.array(TWO_PI)))
        wanted = np.arange(count) * (total / count)
        lo, hi = np.zeros(count), np.full(count, TWO_PI)
        for _ in range(60):  # 2π / 2^60 is below float resolution
            mid = 0.5 * (lo + hi)
            short = spiral_arc_length_m(self.a_m, self.b_m_per_rad, mid) < wanted
            lo, hi = np.where(short, mid, lo), np.where(short, hi, mid)
        theta = 0.5 * (lo + hi)
        theta[0] = 0.0
        return theta

    def slots(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        theta = self.slot_angles_rad(count)
        return self.a_m + self.b_m_per_rad * theta, np.diff(np.append(theta, TWO_PI))


@dataclass(frozen=True)
class PointsFormation:
    """Slot positions relative to the target, in CCW order; only their shape matters."""

    kind: ClassVar[str] = "points"
    xy: Points

    def slots(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        rel = np.array(self.xy, dtype=float).reshape(-1, 2)
        gaps, _ = _ccw_gaps(rel)
        return np.hypot(rel[:, 0], rel[:, 1]), gaps


Formation = UniformFormation | SpacingsFormation | SpiralFormation | PointsFormation


@dataclass(frozen=True)
class ControlSpec:
    """The gains and modes every robot's goal carries (controller.md)."""

    k_r: float = 1.0
    k_theta: float = 1.0
    k_w: float = 0.0
    omega0: float = 0.0  # rad/s, common rotation rate
    feedforward: str = "known"
    dob_tau_s: float = 0.1
    max_speed_mps: float = 0.0  # 0 = unlimited


@dataclass(frozen=True)
class StaticTarget:
    kind: ClassVar[str] = "static"
    position_m: Vec2 = (0.0, 0.0)


@dataclass(frozen=True)
class ConstantVelocityTarget:
    kind: ClassVar[str] = "constant_velocity"
    velocity_mps: Vec2
    position_m: Vec2 = (0.0, 0.0)


@dataclass(frozen=True)
class CircleTarget:
    """Moves on a circle about `position_m`, starting at angle 0 (centre + (radius, 0))."""

    kind: ClassVar[str] = "circle"
    radius_m: float
    rate_rad_s: float
    position_m: Vec2 = (0.0, 0.0)


@dataclass(frozen=True)
class WaypointsTarget:
    """Piecewise-linear through `xy` at constant speed; stops at the end unless `loop`."""

    kind: ClassVar[str] = "waypoints"
    xy: Points
    speed_mps: float
    loop: bool = False


TargetSpec = StaticTarget | ConstantVelocityTarget | CircleTarget | WaypointsTarget


@dataclass(frozen=True)
class WindDisturbance:
    kind: ClassVar[str] = "wind"
    velocity_mps: Vec2


@dataclass(frozen=True)
class SinusoidDisturbance:
    """A vector of constant magnitude turning at `frequency_hz`, seeded phase per robot."""

    kind: ClassVar[str] = "sinusoid"
    amplitude_mps: float
    frequency_hz: float = 0.2


@dataclass(frozen=True)
class RandomDisturbance:
    """Seeded smooth random field, |g_i| <= amplitude_mps always.

    Per robot and axis a few sinusoids up to `max_frequency_hz`: the frequencies are
    shared by all robots (that keeps the field cheap), phases and weights are per robot.
    """

    kind: ClassVar[str] = "random"
    amplitude_mps: float
    max_frequency_hz: float = 0.5


@dataclass(frozen=True)
class VortexDisturbance:
    """Bounded swirl about `centre_m`: peak `strength_mps` at `core_radius_m`, CCW if > 0."""

    kind: ClassVar[str] = "vortex"
    strength_mps: float
    core_radius_m: float
    centre_m: Vec2 = (0.0, 0.0)


DisturbanceSpec = WindDisturbance | SinusoidDisturbance | RandomDisturbance | VortexDisturbance


@dataclass(frozen=True)
class SensingSpec:
    """Optional seeded Gaussian noise on every relative measurement."""

    noise_std_m: float = 0.0
    noise_std_mps: float = 0.0


@dataclass(frozen=True)
class MonitorSpec:
    """What the world watches for while it runs (events and summary counts)."""

    safety_distance_m: float = 1.0  # a pair closer than this is a safety violation
    divergence_window_s: float = 2.0  # errors growing window after window means divergence


@dataclass(frozen=True)
class Scenario:
    """One validated scenario; build it with `load_scenario` or `parse_scenario`."""

    name: str
    seed: int = 0
    duration_s: float = 10.0
    tick_hz: float = 100.0
    mode: str = "lockstep"
    deadline_ms: float = 1000.0  # lockstep: how long the world waits for a tick's commands
    robots: RobotsSpec = RobotsSpec()
    formation: Formation = UniformFormation()
    control: ControlSpec = ControlSpec()
    target: TargetSpec = StaticTarget()
    disturbances: tuple[DisturbanceSpec, ...] = ()
    sensing: SensingSpec = SensingSpec()
    monitors: MonitorSpec = MonitorSpec()
    faults: tuple[Any, ...] = ()  # world.faults.Fault, in file order
    # Where it came from, for error messages; not part of what the scenario is.
    source: str = dataclasses.field(default="<scenario>", compare=False, repr=False)

    @property
    def count(self) -> int:
        return self.robots.count

    @property
    def dt_s(self) -> float:
        return 1.0 / self.tick_hz

    @property
    def ticks(self) -> int:
        return round(self.duration_s * self.tick_hz)

    @cached_property
    def _slots(self) -> tuple[np.ndarray, np.ndarray]:
        radii, gaps = self.formation.slots(self.count)
        radii.flags.writeable = False
        gaps.flags.writeable = False
        return radii, gaps

    @property
    def radii_m(self) -> np.ndarray:
        """R_i for every slot, (N,), read-only."""
        return self._slots[0]

    @property
    def gaps_rad(self) -> np.ndarray:
        """a*_i (CCW angle from slot i to slot i+1) for every slot, (N,), read-only; sums to 2π."""
        return self._slots[1]

    def goals(self, t_ns: int = 0, seq: int = 0) -> list[Goal]:
        """Slot i's goal for robot i, with the scenario's gains and modes."""
        c = self.control
        radii, gaps = self.radii_m.tolist(), self.gaps_rad.tolist()
        return [
            Goal(seq=seq, t_ns=t_ns, radius_m=radii[i], gap_next_rad=gaps[i], gap_prev_rad=gaps[i - 1],
                 k_r=c.k_r, k_theta=c.k_theta, k_w=c.k_w, omega0_rad_s=c.omega0,
                 feedforward=c.feedforward, dob_tau_s=c.dob_tau_s, max_speed_mps=c.max_speed_mps)
            for i in range(self.count)
        ]

    def rng(self, stream: str) -> np.random.Generator:
        """An independent generator per named stream, reproducible from the scenario seed.

        crc32, not hash(): Python salts str hashes per process.
        """
        key = zlib.crc32(stream.encode("utf-8"))
        return np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(key,)))

    def to_dict(self) -> dict[str, Any]:
        """The validated scenario as plain TOML/JSON-able data (defaults filled in)."""
        out = _plain(self)
        del out["source"]
        return out


def _plain(value: Any) -> Any:
    """Dataclasses to dicts (with their `kind`), tuples to lists, recursively."""
    if hasattr(value, "plain") and callable(value.plain):
        return value.plain()
    if is_dataclass(value) and not isinstance(value, type):
        out: dict[str, Any] = {}
        kind = getattr(type(value), "kind", None)
        if isinstance(kind, str):
            out["kind"] = kind
        for f in fields(value):
            out[f.name] = _plain(getattr(value, f.name))
        return out
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


# --- reading and checking TOML data -------------------------------------------------------

_MISSING: Any = object()


def _type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


class _Table:
    """One TOML table being read: typed getters that name the dotted field on failure,
    and `finish()`, which refuses any key that no getter asked for."""

    def __init__(self, data: Any, path: str, source: str) -> None:
        self.path, self.source = path, source
        if not isinstance(data, dict):
            self._fail_at(path, f"expected a table, got {_type_name(data)}")
        self.data: dict[str, Any] = data
        self.used: list[str] = []

    def field(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def _fail_at(self, field: str, problem: str) -> NoReturn:
        raise ScenarioError(self.source, field, problem)

    def fail(self, key: str, problem: str) -> NoReturn:
        self._fail_at(self.field(key), problem)

    def _raw(self, key: str, default: Any) -> Any:
        self.used.append(key)
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            self.fail(key, "missing (required)")
        return default

    def number(self, key: str, default: Any = _MISSING, *, gt: float | None = None,
               ge: float | None = None, le: float | None = None) -> float:
        value = self._raw(key, default)
        if key not in self.data:
            return value
        return _check_number(value, self.field(key), self.source, gt=gt, ge=ge, le=le)

    def integer(self, key: str, default: Any = _MISSING, *, ge: int | None = None,
                le: int | None = None) -> int:
        value = self._raw(key, default)
        if key not in self.data:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"expected an integer, got {_type_name(value)}")
        if ge is not None and value < ge:
            self.fail(key, f"must be >= {ge}, got {value}")
        if le is not None and value > le:
            self.fail(key, f"must be <= {le}, got {value}")
        return value

    def string(self, key: str, default: Any = _MISSING, choices: tuple[str, ...] | None = None,
               what: str = "one of") -> str:
        value = self._raw(key, default)
        if not isinstance(value, str):
            self.fail(key, f"expected a string, got {_type_name(value)}")
        if choices is not None and value not in choices:
            self.fail(key, f"{what} {value!r} (expected one of {', '.join(choices)})")
        return value

    def kind(self, default: Any, choices: tuple[str, ...]) -> str:
        return self.string("kind", default, choices, what="unknown kind")

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        value = self._raw(key, default)
        if not isinstance(value, bool):
            self.fail(key, f"expected true or false, got {_type_name(value)}")
        return value

    def numbers(self, key: str, *, length: int | None = None, gt: float | None = None) -> tuple[float, ...]:
        value = self._raw(key, _MISSING)
        if not isinstance(value, list):
            self.fail(key, f"expected an array of numbers, got {_type_name(value)}")
        if length is not None and len(value) != length:
            self.fail(key, f"expected {length} entries (one per robot, robots.count = {length}), got {len(value)}")
        return tuple(_check_number(x, f"{self.field(key)}[{i}]", self.source, gt=gt) for i, x in enumerate(value))

    def vec2(self, key: str, default: Any = _MISSING) -> Vec2:
        value = self._raw(key, default)
        if key not in self.data:
            return value
        return _check_vec2(value, self.field(key), self.source)

    def points(self, key: str, *, length: int | None = None) -> Points:
        value = self._raw(key, _MISSING)
        if not isinstance(value, list) or not value:
            self.fail(key, f"expected a non-empty array of [x, y] pairs, got {_type_name(value)}")
        if length is not None and len(value) != length:
            self.fail(key, f"expected {length} points (one per robot, robots.count = {length}), got {len(value)}")
        return tuple(_check_vec2(p, f"{self.field(key)}[{i}]", self.source) for i, p in enumerate(value))

    def table(self, key: str) -> _Table:
        """A sub-table (or inline table); an absent one reads as empty, so defaults apply."""
        return _Table(self._raw(key, {}), self.field(key), self.source)

    def tables(self, key: str) -> list[_Table]:
        """An array of tables (`[[key]]`), each named `key[i]`."""
        value = self._raw(key, [])
        if not isinstance(value, list):
            self.fail(key, f"expected an array of tables, got {_type_name(value)}")
        return [_Table(item, f"{self.field(key)}[{i}]", self.source) for i, item in enumerate(value)]

    def finish(self) -> None:
        for key in self.data:
            if key not in self.used:
                expected = ", ".join(sorted(set(self.used))) or "no keys"
                self.fail(key, f"unknown key (expected one of {expected})")


def _check_number(value: Any, field: str, source: str, *, gt: float | None = None,
                  ge: float | None = None, le: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(source, field, f"expected a number, got {_type_name(value)}")
    try:
        x = float(value)
    except OverflowError:  # a TOML integer beyond any float
        raise ScenarioError(source, field, f"must be finite, got an integer of {len(str(abs(value)))} digits") from None
    if not math.isfinite(x):
        raise ScenarioError(source, field, f"must be finite, got {x}")
    if gt is not None and not x > gt:
        raise ScenarioError(source, field, f"must be > {gt:g}, got {x:g}")
    if ge is not None and not x >= ge:
        raise ScenarioError(source, field, f"must be >= {ge:g}, got {x:g}")
    if le is not None and not x <= le:
        raise ScenarioError(source, field, f"must be <= {le:g}, got {x:g}")
    return x


def _check_vec2(value: Any, field: str, source: str) -> Vec2:
    if not isinstance(value, list) or len(value) != 2:
        raise ScenarioError(source, field, "expected [x, y], two numbers")
    return (_check_number(value[0], f"{field}[0]", source), _check_number(value[1], f"{field}[1]", source))


def _parse_target(t: _Table) -> TargetSpec:
    kind = t.kind("static", ("static", "constant_velocity", "circle", "waypoints"))
    spec: TargetSpec
    if kind == "static":
        spec = StaticTarget(position_m=t.vec2("position_m", (0.0, 0.0)))
    elif kind == "constant_velocity":
        spec = ConstantVelocityTarget(velocity_mps=t.vec2("velocity_mps"),
                                      position_m=t.vec2("position_m", (0.0, 0.0)))
    elif kind == "circle":
        spec = CircleTarget(radius_m=t.number("radius_m", ge=0.0), rate_rad_s=t.number("rate_rad_s"),
                            position_m=t.vec2("position_m", (0.0, 0.0)))
    else:
        spec = WaypointsTarget(xy=t.points("xy"), speed_mps=t.number("speed_mps", gt=0.0),
                               loop=t.boolean("loop", False))
    t.finish()
    return spec


def target_start_m(spec: TargetSpec) -> np.ndarray:
    """The target's position at t = 0 (what initial positions are relative to)."""
    from .dynamics import target_state  # dynamics imports this module's types

    return target_state(spec, 0.0)[0]


def _parse_initial(t: _Table, count: int, target0: np.ndarray) -> InitialSpec:
    kind = t.kind("random", ("random", "points"))
    spec: InitialSpec
    if kind == "random":
        hw = t.number("half_width_m", 150.0, gt=0.0)
        spec = RandomInitial(half_width_m=hw,
                             min_target_distance_m=t.number("min_target_distance_m", 10.0, ge=0.0),
                             min_separation_m=t.number("min_separation_m", 5.0, ge=0.0))
        t.finish()
        if spec.min_target_distance_m >= hw * math.sqrt(2.0):
            t.fail("min_target_distance_m", f"must be < half_width_m·√2 ({hw * math.sqrt(2.0):g}), "
                   f"got {spec.min_target_distance_m:g}: no point of the square is that far")
        s = spec.min_separation_m
        # Discs of diameter s around the points lie in a square of side 2hw + s.
        if count > 1 and count * math.pi * s * s / 4.0 > _DISC_PACKING_DENSITY * (2.0 * hw + s) ** 2:
            t.fail("min_separation_m", f"{count} robots {s:g} m apart cannot fit in a "
                   f"{2.0 * hw:g} m square (robots.initial.half_width_m = {hw:g})")
        return spec
    xy = t.points("xy", length=count)
    t.finish()
    rel = np.array(xy, dtype=float) - target0
    on_target = np.flatnonzero(np.hypot(rel[:, 0], rel[:, 1]) == 0.0)
    if on_target.size:
        t.fail(f"xy[{on_target[0]}]", "on the target's initial position")
    _, bad = _ccw_gaps(rel)
    if bad is not None:
        t.fail("xy", f"points must be in CCW order around the target's start (angles from point 0 "
               f"increasing strictly, within one turn); point {bad} breaks it")
    return PointsInitial(xy=xy)


def _parse_formation(t: _Table, count: int) -> Formation:
    kind = t.kind("uniform", ("uniform", "spacings", "spiral", "points"))
    spec: Formation
    if kind == "uniform":
        spec = UniformFormation(radius_m=t.number("radius_m", 100.0, gt=0.0))
    elif kind == "spacings":
        angles = t.numbers("angles_rad", length=count, gt=0.0)
        total = math.fsum(angles)
        if abs(total - TWO_PI) > ANGLE_SUM_TOL_RAD:
            t.fail("angles_rad", f"must sum to 2π ({TWO_PI:.4f}), got {total:.4f}")
        spec = SpacingsFormation(angles_rad=angles, radii_m=t.numbers("radii_m", length=count, gt=0.0))
    elif kind == "spiral":
        spec = SpiralFormation(a_m=t.number("a_m", gt=0.0), b_m_per_rad=t.number("b_m_per_rad", ge=0.0))
    else:
        xy = t.points("xy", length=count)
        rel = np.array(xy, dtype=float)
        on_target = np.flatnonzero(np.hypot(rel[:, 0], rel[:, 1]) == 0.0)
        if on_target.size:
            t.fail(f"xy[{on_target[0]}]", "a slot on the target (radius 0)")
        _, bad = _ccw_gaps(rel)
        if bad is not None:
            t.fail("xy", f"points must be in CCW order around the target (angles from point 0 "
                   f"increasing strictly, within one turn); point {bad} breaks it")
        spec = PointsFormation(xy=xy)
    t.finish()
    return spec


def _parse_control(t: _Table) -> ControlSpec:
    spec = ControlSpec(
        k_r=t.number("k_r", 1.0, gt=0.0),
        k_theta=t.number("k_theta", 1.0, gt=0.0),
        k_w=t.number("k_w", 0.0, ge=0.0),
        omega0=t.number("omega0", 0.0),
        feedforward=t.string("feedforward", "known", FEEDFORWARD_MODES),
        dob_tau_s=t.number("dob_tau_s", 0.1, gt=0.0),
        max_speed_mps=t.number("max_speed_mps", 0.0, ge=0.0),
    )
    t.finish()
    return spec


def _parse_disturbance(t: _Table) -> DisturbanceSpec:
    kind = t.kind(_MISSING, ("wind", "sinusoid", "random", "vortex"))
    spec: DisturbanceSpec
    if kind == "wind":
        spec = WindDisturbance(velocity_mps=t.vec2("velocity_mps"))
    elif kind == "sinusoid":
        spec = SinusoidDisturbance(amplitude_mps=t.number("amplitude_mps", ge=0.0),
                                   frequency_hz=t.number("frequency_hz", 0.2, ge=0.0))
    elif kind == "random":
        spec = RandomDisturbance(amplitude_mps=t.number("amplitude_mps", ge=0.0),
                                 max_frequency_hz=t.number("max_frequency_hz", 0.5, gt=0.0))
    else:
        spec = VortexDisturbance(strength_mps=t.number("strength_mps"),
                                 core_radius_m=t.number("core_radius_m", gt=0.0),
                                 centre_m=t.vec2("centre_m", (0.0, 0.0)))
    t.finish()
    return spec


def parse_scenario(data: dict[str, Any], source: str = "<scenario>", *, robots: int | None = None,
                   duration_s: float | None = None, seed: int | None = None) -> Scenario:
    """Validate already-parsed TOML data (or `Scenario.to_dict()` output) into a Scenario.

    `robots`, `duration_s` and `seed` override the file (the CLI's flags) and are
    checked like the file's own values.
    """
    if not isinstance(data, dict):
        raise ScenarioError(source, "", f"expected a table at the top level, got {_type_name(data)}")
    data = dict(data)
    if duration_s is not None:
        data["duration_s"] = duration_s
    if seed is not None:
        data["seed"] = seed
    if robots is not None:
        table = data.get("robots", {})
        data["robots"] = {**table, "count": robots} if isinstance(table, dict) else table

    top = _Table(data, "", source)
    default_name = Path(source).stem if source.endswith(".toml") else "scenario"
    name = top.string("name", default_name)
    if not name.strip():
        top.fail("name", "must not be empty")
    seed_value = top.integer("seed", 0, ge=0)
    duration = top.number("duration_s", 10.0, gt=0.0)
    tick_hz = top.number("tick_hz", 100.0, gt=0.0, le=MAX_TICK_HZ)
    if round(duration * tick_hz) < 1:
        top.fail("duration_s", f"shorter than one tick ({1.0 / tick_hz:g} s at tick_hz = {tick_hz:g})")
    mode = top.string("mode", "lockstep", MODES)
    deadline_ms = top.number("deadline_ms", 1000.0, gt=0.0)

    target = _parse_target(top.table("target"))
    rt = top.table("robots")
    count = rt.integer("count", 9, ge=1, le=MAX_ROBOTS)
    lost_policy = rt.string("lost_policy", "hold", LOST_POLICIES)
    initial = _parse_initial(rt.table("initial"), count, target_start_m(target))
    rt.finish()
    formation = _parse_formation(top.table("formation"), count)
    control = _parse_control(top.table("control"))
    disturbances = tuple(_parse_disturbance(t) for t in top.tables("disturbances"))
    st = top.table("sensing")
    sensing = SensingSpec(noise_std_m=st.number("noise_std_m", 0.0, ge=0.0),
                          noise_std_mps=st.number("noise_std_mps", 0.0, ge=0.0))
    st.finish()
    mt = top.table("monitors")
    monitors = MonitorSpec(safety_distance_m=mt.number("safety_distance_m", 1.0, ge=0.0),
                           divergence_window_s=mt.number("divergence_window_s", 2.0, gt=0.0))
    mt.finish()
    from .faults import parse_fault

    faults = [parse_fault(ft, count, duration) for ft in top.tables("faults")]
    top.finish()

    return Scenario(name=name, seed=seed_value, duration_s=duration, tick_hz=tick_hz, mode=mode,
                    deadline_ms=deadline_ms,
                    robots=RobotsSpec(count=count, initial=initial, lost_policy=lost_policy),
                    formation=formation, control=control, target=target, disturbances=disturbances,
                    sensing=sensing, monitors=monitors, faults=tuple(faults), source=source)


def load_scenario(path: str | Path, *, robots: int | None = None, duration_s: float | None = None,
                  seed: int | None = None) -> Scenario:
    """Read and validate a scenario TOML file; every failure is a one-line ScenarioError."""
    source = str(path)
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ScenarioError(source, "", "no such file") from None
    except IsADirectoryError:
        raise ScenarioError(source, "", "is a directory, not a scenario file") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(source, "", f"not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise ScenarioError(source, "", f"cannot read: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "", f"invalid TOML: {exc}") from None
    return parse_scenario(data, source, robots=robots, duration_s=duration_s, seed=seed)


# --- initial positions --------------------------------------------------------------------


def _label_ccw(pos: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Reorder rows so ids 0..N-1 increase in angle about `centre` (the paper's labelling)."""
    rel = pos - centre
    order = np.argsort(np.arctan2(rel[:, 1], rel[:, 0]), kind="stable")
    return pos[order]


def _sample_random(spec: RandomInitial, count: int, centre: np.ndarray, rng: np.random.Generator,
                   source: str) -> np.ndarray:
    """Sequential rejection sampling; a grid of cells of side min_separation keeps it O(N)."""
    hw, d_min, s = spec.half_width_m, spec.min_target_distance_m, spec.min_separation_m
    cells: dict[tuple[int, int], list[int]] = {}
    out = np.empty((count, 2))
    placed = 0
    misses = 0
    batch = np.empty((0, 2))
    j = 0
    while placed < count:
        if j == len(batch):
            batch = rng.uniform(-hw, hw, size=(max(256, count - placed), 2))
            j = 0
        x, y = batch[j]
        j += 1
        ok = x * x + y * y >= d_min * d_min
        if ok and s > 0.0:
            cx, cy = int(math.floor(x / s)), int(math.floor(y / s))
            for gx in (cx - 1, cx, cx + 1):
                for gy in (cy - 1, cy, cy + 1):
                    for k in cells.get((gx, gy), ()):
                        if (out[k, 0] - x) ** 2 + (out[k, 1] - y) ** 2 < s * s:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
        if not ok:
            misses += 1
            if misses >= MAX_PLACEMENT_ATTEMPTS:
                raise ScenarioError(source, "robots.initial",
                                    f"placed only {placed} of {count} robots: {MAX_PLACEMENT_ATTEMPTS} random "
                                    f"tries in a row failed (square too small for min_separation_m = {s:g} "
                                    f"and min_target_distance_m = {d_min:g})")
            continue
        misses = 0
        out[placed] = (x, y)
        if s > 0.0:
            cells.setdefault((int(math.floor(x / s)), int(math.floor(y / s))), []).append(placed)
        placed += 1
    return out + centre


def initial_positions(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    """Absolute start positions (N, 2), ids in increasing CCW angle about the target's start.

    Pass `scenario.rng("initial")` for the reproducible draw. Raises ScenarioError when
    random placement is impossible.
    """
    centre = target_start_m(scenario.target)
    spec = scenario.robots.initial
    if isinstance(spec, PointsInitial):
        return np.array(spec.xy, dtype=float)  # validated CCW at load
    pos = _sample_random(spec, scenario.count, centre, rng, scenario.source)
    return _label_ccw(pos, centre)
