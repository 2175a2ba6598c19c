"""The formation law of design/controller.md: a pure continuous-time law and its discrete step.

`rates` is the law itself: the command and the derivative of the internal state v*, in
plain floats because a robot calls it hundreds of times a second. `step` is the
controller a robot process calls once per sense: forward-Euler integration of v*, the
feed-forward, the first-step initialisation and saturation with anti-windup. No I/O and
no globals: everything the controller remembers is in `LawState`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from protocol.messages import MAX_MAGNITUDE, Goal, Sense

Vec2 = tuple[float, float]

TWO_PI = 2.0 * math.pi
# alpha+ + alpha- may exceed 2π by rounding (N = 2 gives exactly 2π); beyond this it is a wrap.
WRAP_TOLERANCE_RAD = 1e-9
# Pulls a saturated command a few ulps inside the limit, so |u| <= max holds however |u| is rounded.
_SATURATION_SHRINK = 1.0 - 2.0**-50
_ZERO: Vec2 = (0.0, 0.0)
# A sense more than MAX_GAP_S after the previous one (a partition, a lost router, a freeze) or
# more than MAX_SENSE_GAP_S before it (a sender's clock jumped back, or the previous sense came
# from far in the future) restarts the law instead of integrating v* across the gap: after a
# router outage one Euler step over 57 s sent the formation to 1e58 m, and a sense 146 years
# ahead gave 1e12 m/s and then stuck the clock in the future.
MAX_GAP_S = 1.0
MAX_SENSE_GAP_S = 60.0


def ccw(ax: float, ay: float, bx: float, by: float) -> float:
    """CCW angle from ray a to ray b in [0, 2π); 0 when either is the zero vector."""
    angle = math.atan2(ax * by - ay * bx, ax * bx + ay * by)
    if angle < 0.0:
        angle += TWO_PI
        if angle >= TWO_PI:  # a tiny negative angle rounds to 2π: it is on the ray
            angle = 0.0
    return angle


def _direction(v: Vec2 | None, eps: float) -> float | None:
    """The polar angle of v, or None when v is missing or too short to have one."""
    if v is None or math.hypot(v[0], v[1]) < eps:
        return None
    return math.atan2(v[1], v[0])


def frame(p: Vec2, dp_next: Vec2 | None, dp_prev: Vec2 | None, goal: Goal) -> tuple[float, Vec2]:
    """Distance to the target and the radial unit vector e_r, regularised on the target.

    Off the target e_r = p/rho. Within eps_rho_m of it (e_r is 0/0) the robot puts itself
    on the bisector of the CCW arc from P- to P+ (the whole circle when they coincide, as
    for N = 2); with one neighbour, where the goal gap puts it from that neighbour.
    """
    px, py = p
    eps = goal.eps_rho_m
    rho = math.hypot(px, py)
    if rho >= eps:
        return rho, (px / rho, py / rho)
    p_next = None if dp_next is None else (px + dp_next[0], py + dp_next[1])
    p_prev = None if dp_prev is None else (px + dp_prev[0], py + dp_prev[1])
    theta_next, theta_prev = _direction(p_next, eps), _direction(p_prev, eps)
    if theta_next is not None and theta_prev is not None:
        arc = (theta_next - theta_prev) % TWO_PI
        if arc == 0.0 or arc >= TWO_PI:
            arc = TWO_PI
        theta = theta_prev + 0.5 * arc
    elif theta_next is not None:
        theta = theta_next - goal.gap_next_rad
    elif theta_prev is not None:
        theta = theta_prev + goal.gap_prev_rad
    else:
        return rho, (1.0, 0.0)
    return rho, (math.cos(theta), math.sin(theta))


def rates(
    p: Vec2,
    q: Vec2,
    dp_next: Vec2 | None,
    dv_next: Vec2 | None,
    dp_prev: Vec2 | None,
    dv_prev: Vec2 | None,
    goal: Goal,
    vstar: Vec2,
    d: Vec2,
) -> tuple[Vec2, Vec2]:
    """The continuous-time law: (u, v*') from the measurements, the state v* and feed-forward d.

    p, q are my position and velocity relative to the target (me minus target); dp, dv
    those of a neighbour relative to me (neighbour minus me), None when it is not sensed.
    A missing neighbour drops its gap term from dA; with neither only k_w remains.
    """
    px, py = p
    qx, qy = q
    eps = goal.eps_rho_m
    rho, (erx, ery) = frame(p, dp_next, dp_prev, goal)
    etx, ety = -ery, erx
    rho_div = rho if rho > eps else eps
    rho_dot = qx * erx + qy * ery
    omega = (px * qy - py * qx) / (rho_div * rho_div)
    eps2 = eps * eps

    has_next = has_prev = False
    alpha_next = alpha_prev = rate_next = rate_prev = 0.0
    if dp_next is not None and dv_next is not None:
        has_next = True
        sx, sy = px + dp_next[0], py + dp_next[1]
        wx, wy = qx + dv_next[0], qy + dv_next[1]
        alpha_next = ccw(erx, ery, sx, sy)
        rate_next = (sx * wy - sy * wx) / max(sx * sx + sy * sy, eps2) - omega
    if dp_prev is not None and dv_prev is not None:
        has_prev = True
        sx, sy = px + dp_prev[0], py + dp_prev[1]
        wx, wy = qx + dv_prev[0], qy + dv_prev[1]
        alpha_prev = ccw(sx, sy, erx, ery)
        rate_prev = omega - (sx * wy - sy * wx) / max(sx * sx + sy * sy, eps2)
    excess = alpha_next + alpha_prev - TWO_PI
    if has_next and has_prev and excess > WRAP_TOLERANCE_RAD:
        # Going CCW from me, P- comes before P+: the order is broken somewhere. Either the
        # larger angle wrapped past my ray (that neighbour is really 2π - larger clockwise of
        # me, a small negative angle), or P- and P+ are `excess` out of order between
        # themselves, far from my ray: as for N = 2, where they are one robot measured twice
        # with different noise. Take the smaller break; unwrapping the second case would
        # throw a whole turn into dA.
        larger = max(alpha_next, alpha_prev)
        if TWO_PI - larger < excess:
            if alpha_next >= alpha_prev:
                alpha_next -= TWO_PI
            else:
                alpha_prev -= TWO_PI

    gap_next, gap_prev = goal.gap_next_rad, goal.gap_prev_rad
    e_next = alpha_next - gap_next if has_next else 0.0
    e_prev = alpha_prev - gap_prev if has_prev else 0.0
    gap_sum = gap_prev + gap_next
    d_alpha = (gap_prev * e_next - gap_next * e_prev) / gap_sum
    d_alpha_dot = (gap_prev * rate_next - gap_next * rate_prev) / gap_sum

    k_r, k_th, omega0 = goal.k_r, goal.k_theta, goal.omega0_rad_s
    a_r = -k_r * k_r * (rho - goal.radius_m) - 2.0 * k_r * rho_dot
    a_th = k_th * k_th * d_alpha + 2.0 * k_th * d_alpha_dot + goal.k_w * (omega0 - omega)
    c_r = a_r - rho * omega * omega + rho * omega * omega0
    c_th = rho * a_th + (2.0 * omega - omega0) * rho_dot
    vstar_dot = (c_r * erx + c_th * etx, c_r * ery + c_th * ety)
    swirl = omega0 * rho
    u = (d[0] + swirl * etx + vstar[0], d[1] + swirl * ety + vstar[1])
    return u, vstar_dot


@dataclass(frozen=True, slots=True)
class LawState:
    """What the controller remembers between senses.

    vstar is the law's internal velocity state, d the feed-forward estimate (for dob),
    w = u - d of the last applied command (dob compares it with the next q), vstar_dot
    the rates of the latest step (already integrated: kept for inspection), u the last applied command
    (held if a step cannot compute one) and t_ns the latest sense time (None before any).
    """

    vstar: Vec2 = _ZERO
    d: Vec2 = _ZERO
    w: Vec2 = _ZERO
    vstar_dot: Vec2 = _ZERO
    u: Vec2 = _ZERO
    t_ns: int | None = None


def initial_state() -> LawState:
    """The state before the first sense: the first step initialises v* from it."""
    return LawState()


def _finite(*vectors: Vec2) -> bool:
    """Finite, and within what a message may carry (so the world never refuses our command)."""
    return all(-MAX_MAGNITUDE <= x <= MAX_MAGNITUDE for v in vectors for x in v)


def step(sense: Sense, goal: Goal, state: LawState) -> tuple[Vec2, LawState]:
    """The discrete controller: one sense in, the command to apply until the next one out.

    Deterministic and total: if anything cannot be computed (e.g. a hand-made Goal with a
    zero gain sum), it returns the previous command and the unchanged state.
    """
    try:
        return _step(sense, goal, state)
    except (ArithmeticError, ValueError):
        return state.u, state


def _step(sense: Sense, goal: Goal, state: LawState) -> tuple[Vec2, LawState]:
    tx, ty, tvx, tvy = sense.target
    p = (-tx, -ty)
    q = (-tvx, -tvy)
    nxt, prv = sense.next, sense.prev
    dp_next = None if nxt is None else (nxt[0], nxt[1])
    dv_next = None if nxt is None else (nxt[2], nxt[3])
    dp_prev = None if prv is None else (prv[0], prv[1])
    dv_prev = None if prv is None else (prv[2], prv[3])
    mode = goal.feedforward
    target_vel = sense.target_vel if mode == "known" and sense.target_vel is not None else None

    dt = 0.0 if state.t_ns is None else (sense.t_ns - state.t_ns) * 1e-9
    # Back after a long silence (a partition, a lost router, a freeze), or a sense from far in
    # the past or future: one Euler step across the gap would be unstable (or wedge the clock),
    # so the law starts again from what it measures now.
    first = state.t_ns is None or dt > MAX_GAP_S or dt < -MAX_SENSE_GAP_S
    if first:
        state, dt = LawState(), 0.0
    advance = dt > 0.0  # a repeated or out-of-order sense neither integrates nor moves time back

    if target_vel is not None:
        d = (target_vel[0], target_vel[1])
    elif mode == "dob" and advance:
        # d' = (w - q)/tau with w and q of the same age: q now answers the command held since.
        d = (state.d[0] + dt * (state.w[0] - q[0]) / goal.dob_tau_s,
             state.d[1] + dt * (state.w[1] - q[1]) / goal.dob_tau_s)
    elif mode == "dob" and not first:
        d = state.d
    else:
        d = _ZERO

    if first:
        # Start from the current velocity v_c + q (v_c unknown outside `known`: taken as 0).
        rho, (erx, ery) = frame(p, dp_next, dp_prev, goal)
        swirl = goal.omega0_rad_s * rho
        vcx, vcy = target_vel if target_vel is not None else _ZERO
        vstar = ((vcx + q[0]) - d[0] - swirl * -ery, (vcy + q[1]) - d[1] - swirl * erx)
    else:
        vstar = state.vstar

    u, vstar_dot = rates(p, q, dp_next, dv_next, dp_prev, dv_prev, goal, vstar, d)
    if advance:
        # Semi-implicit Euler: integrate v* with the rate of the freshest measurement (v*' does
        # not depend on v*, and u is v* plus terms of the measurement), one tick less of lag
        # than using the previous rate; measured closer to the continuous closed form.
        vstar = (vstar[0] + dt * vstar_dot[0], vstar[1] + dt * vstar_dot[1])
        u = (u[0] + dt * vstar_dot[0], u[1] + dt * vstar_dot[1])

    limit = goal.max_speed_mps
    speed = math.hypot(u[0], u[1])
    if limit > 0.0 and speed > limit:
        scale = limit / speed * _SATURATION_SHRINK
        sat = (u[0] * scale, u[1] * scale)
        # Anti-windup: v* takes what the applied command leaves after d + omega0 rho e_th.
        vstar = (vstar[0] + (sat[0] - u[0]), vstar[1] + (sat[1] - u[1]))
        u = sat

    w = (u[0] - d[0], u[1] - d[1])
    if not _finite(u, vstar, d, w, vstar_dot):
        return state.u, state
    t_ns = sense.t_ns if first or advance else state.t_ns
    return u, LawState(vstar=vstar, d=d, w=w, vstar_dot=vstar_dot, u=u, t_ns=t_ns)


def applied(state: LawState, u_applied: Vec2) -> LawState:
    """The law's state once its command `state.u` was applied as `u_applied` (a robot model's
    actuator limits: `agents.models`): v* takes the difference, as the speed limit's anti-windup
    does, and the applied command becomes the one the disturbance observer compares with."""
    du = (u_applied[0] - state.u[0], u_applied[1] - state.u[1])
    if du == _ZERO:
        return state
    vstar = (state.vstar[0] + du[0], state.vstar[1] + du[1])
    w = (u_applied[0] - state.d[0], u_applied[1] - state.d[1])
    if not _finite(u_applied, vstar, w):
        return state
    return dataclasses.replace(state, vstar=vstar, w=w, u=u_applied)
