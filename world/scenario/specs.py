"""The validated scenario as frozen dataclasses: `Scenario` and its parts.

Owns what a scenario *is* (robots, formation, control, target, disturbances, sensing,
monitors) and what follows from it alone (slots, goals, seeded streams, `to_dict`).
Reading and checking a file is `world.scenario.file`; at run time this module imports
no other part of the world.
"""

from __future__ import annotations

import dataclasses
import json
import math
import zlib
from dataclasses import dataclass, fields, is_dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from protocol.messages import Goal
from world import libm

if TYPE_CHECKING:  # only to annotate Scenario.faults; at run time the specs stay a leaf
    from .faultplan import Fault

TWO_PI = 2.0 * math.pi
MODES = ("lockstep", "realtime")
LOST_POLICIES = ("hold", "remove")
RECORDER_FAILURE_POLICIES = ("continue", "stop")
RNG_STREAMS = ("initial", "disturbance", "sensing")
MODELS = ("point", "unicycle", "double_integrator")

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
class PointModel:
    """A kinematic point, r' = u + g(r, t): the paper's robot, and the default."""

    kind: ClassVar[str] = "point"

    def goal_fields(self) -> dict[str, Any]:
        """What a robot's goal carries of its model: nothing for a point (its goal bytes are unchanged)."""
        return {}


@dataclass(frozen=True)
class UnicycleModel:
    """A differential-drive robot: axle (x, y), heading θ, inputs (v, ω); its reference point
    (the one it senses from and is sensed at) is `offset_m` ahead of the axle."""

    kind: ClassVar[str] = "unicycle"
    offset_m: float
    max_speed_mps: float  # |v|, the forward speed
    max_turn_rate_rad_s: float  # |ω|

    def goal_fields(self) -> dict[str, Any]:
        """What a robot's goal carries of its model (see `protocol.messages.Goal`)."""
        return {"model": self.kind, "offset_m": self.offset_m, "model_max_speed_mps": self.max_speed_mps,
                "max_turn_rate_rad_s": self.max_turn_rate_rad_s}


@dataclass(frozen=True)
class DoubleIntegratorModel:
    """A body driven by acceleration, v' = a + g(r, t), |a| <= `max_accel_mps2`; the robot
    tracks the law's velocity with an inner loop a = k_v (u - v) of gain `inner_gain_per_s`."""

    kind: ClassVar[str] = "double_integrator"
    max_accel_mps2: float
    inner_gain_per_s: float

    def goal_fields(self) -> dict[str, Any]:
        """What a robot's goal carries of its model (see `protocol.messages.Goal`)."""
        return {"model": self.kind, "max_accel_mps2": self.max_accel_mps2,
                "inner_gain_per_s": self.inner_gain_per_s}


ModelSpec = PointModel | UnicycleModel | DoubleIntegratorModel


@dataclass(frozen=True)
class RobotsSpec:
    """How many robots, where they start, what becomes of a lost robot's body, and what a body is."""

    count: int = 9
    initial: InitialSpec = RandomInitial()
    lost_policy: str = "hold"  # a lost robot's body stays ("hold") or leaves the ring ("remove")
    model: ModelSpec = PointModel()

    def plain(self) -> dict[str, Any]:
        """As a scenario file writes it: `model` and its keys flat in [robots], absent for a point
        (so a point scenario's `to_dict`, and the run_start event holding it, is unchanged)."""
        out: dict[str, Any] = {"count": self.count, "initial": _plain(self.initial), "lost_policy": self.lost_policy}
        if not isinstance(self.model, PointModel):
            out["model"] = self.model.kind
            out.update({f.name: getattr(self.model, f.name) for f in fields(self.model)})
        return out


def ccw_gaps(rel: np.ndarray) -> tuple[np.ndarray, int | None]:
    """CCW angles from point i to i+1 (the last closing to 2π) and the first bad index.

    The order is good when the angles about the origin, starting from point 0,
    increase strictly and stay within one turn; otherwise the index of the first
    point that breaks it is returned (the gaps are then meaningless).
    """
    n = rel.shape[0]
    phi = libm.atan2(rel[:, 1], rel[:, 0])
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
        """(R_i, a*_i) for slots 0..count-1, as the scenario lists them."""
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
    return first + 0.5 * b * libm.log1p(x)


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
        """(R_i, a*_i) for slots 0..count-1: radii on the spiral, gaps between the slots' angles."""
        theta = self.slot_angles_rad(count)
        return self.a_m + self.b_m_per_rad * theta, np.diff(np.append(theta, TWO_PI))


@dataclass(frozen=True)
class PointsFormation:
    """Slot positions relative to the target, in CCW order; only their shape matters."""

    kind: ClassVar[str] = "points"
    xy: Points

    def slots(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """(R_i, a*_i) for slots 0..count-1: each point's distance from the target and the CCW gap to the next."""
        rel = np.array(self.xy, dtype=float).reshape(-1, 2)
        gaps, _ = ccw_gaps(rel)
        return np.hypot(rel[:, 0], rel[:, 1]), gaps


Formation = UniformFormation | SpacingsFormation | SpiralFormation | PointsFormation


@dataclass(frozen=True)
class ControlSpec:
    """The gains and modes every robot's goal carries (docs/theory.md, "The law as implemented")."""

    k_r: float = 1.0
    k_theta: float = 1.0
    k_w: float = 0.0
    omega0: float = 0.0  # rad/s, common rotation rate
    feedforward: str = "known"
    dob_tau_s: float = 0.1
    max_speed_mps: float = 0.0  # 0 = unlimited
    # A plug-in law (agents.plugin): its import path ("" = the paper's law) and its params, the
    # scenario's [control.params] as sorted-key JSON text (kept as text: the spec stays hashable).
    law: str = ""
    params_json: str = ""

    @property
    def params(self) -> dict[str, Any]:
        """The plug-in law's params, as the scenario wrote them."""
        return json.loads(self.params_json) if self.params_json else {}

    def plain(self) -> dict[str, Any]:
        """As a scenario file writes it: `law` and `params` only for a plug-in law (so every
        other scenario's `to_dict`, and the run_start event holding it, is unchanged)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("law", "params_json")}
        if self.law:
            out["law"], out["params"] = self.law, self.params
        return out


@dataclass(frozen=True)
class StaticTarget:
    """A target that stays at `position_m`."""
    kind: ClassVar[str] = "static"
    position_m: Vec2 = (0.0, 0.0)


@dataclass(frozen=True)
class ConstantVelocityTarget:
    """A target moving at `velocity_mps` from `position_m`."""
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
    """A constant, uniform velocity added to every robot."""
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
class RecorderSpec:
    """What the world does when the recorder announces it can no longer write (disk full,
    log directory gone, read-only): the swarm runs on ("continue") or the run ends at the
    next tick, cleanly, as if stopped ("stop")."""

    on_failure: str = "continue"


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
    recorder: RecorderSpec = RecorderSpec()
    faults: tuple[Fault, ...] = ()  # in file order
    # Where it came from, for error messages; not part of what the scenario is.
    source: str = dataclasses.field(default="<scenario>", compare=False, repr=False)

    @property
    def count(self) -> int:
        """How many robots (slots) the scenario has."""
        return self.robots.count

    @property
    def dt_s(self) -> float:
        """The tick length, s."""
        return 1.0 / self.tick_hz

    @property
    def ticks(self) -> int:
        """How many ticks the run lasts (`duration_s` at `tick_hz`, rounded)."""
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
        model = self.robots.model.goal_fields()
        if c.law:  # how long the law may take per sense: the world's deadline for a command
            deadline_s = self.deadline_ms / 1000.0 if self.mode == "lockstep" else 2.0 / self.tick_hz
            model = {**model, "law": c.law, "law_params": c.params_json, "law_deadline_s": deadline_s}
        radii, gaps = self.radii_m.tolist(), self.gaps_rad.tolist()
        return [
            Goal(seq=seq, t_ns=t_ns, radius_m=radii[i], gap_next_rad=gaps[i], gap_prev_rad=gaps[i - 1],
                 k_r=c.k_r, k_theta=c.k_theta, k_w=c.k_w, omega0_rad_s=c.omega0,
                 feedforward=c.feedforward, dob_tau_s=c.dob_tau_s, max_speed_mps=c.max_speed_mps, **model)
            for i in range(self.count)
        ]

    def rng(self, stream: str, segment: int | None = None) -> np.random.Generator:
        """An independent generator per named stream, reproducible from the scenario seed.

        `segment` (a resumed world's first tick) starts a new seeded segment of the stream: a
        world that resumes a crashed run cannot continue the old generators bit for bit, so
        its noise and fault draws come from streams of their own, as reproducible.
        crc32, not hash(): Python salts str hashes per process.
        """
        key = zlib.crc32(stream.encode("utf-8"))
        spawn_key = (key,) if segment is None else (key, segment)
        return np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=spawn_key))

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
