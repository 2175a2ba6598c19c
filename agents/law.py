"""The formation law of docs/theory.md ("The law as implemented"): a pure continuous-time law and its discrete step.

`rates` is the law itself: the command and the derivative of the internal state v*. `step`
is the controller a robot process calls once per sense: forward-Euler integration of v*,
the feed-forward, the first-step initialisation and saturation with anti-windup. No I/O
and no globals: everything the controller remembers is in `LawState`.

The law is defined once, batched (`agents.specialise`): `ccw_xp`, `frame_xp`, `rates_xp`
and `step_xp` take an array namespace `xp` and work on arrays of any shape, every robot of
every point at once (the `fast` study executor calls them with numpy). `ccw`, `frame`,
`rates` and `step` are their scalar forms, compiled from the same source for plain floats
because a robot calls them hundreds of times a second.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from protocol.messages import MAX_MAGNITUDE, Goal, Sense

from .specialise import SCALAR, scalar_forms

Vec2 = tuple[float, float]

TWO_PI = 2.0 * math.pi
# alpha+ + alpha- may exceed 2π by rounding (N = 2 gives exactly 2π); beyond this it is a wrap.
WRAP_TOLERANCE_RAD = 1e-9
# Pulls a saturated command a few ulps inside the limit, so |u| <= max holds however |u| is rounded.
_SATURATION_SHRINK = 1.0 - 2.0**-50
_ZERO: Vec2 = (0.0, 0.0)
_ZERO4 = (0.0, 0.0, 0.0, 0.0)
# A sense more than MAX_GAP_S after the previous one (a partition, a lost router, a freeze) or
# more than MAX_SENSE_GAP_S before it (a sender's clock jumped back, or the previous sense came
# from far in the future) restarts the law instead of integrating v* across the gap: after a
# router outage one Euler step over 57 s sent the formation to 1e58 m, and a sense 146 years
# ahead gave 1e12 m/s and then stuck the clock in the future.
MAX_GAP_S = 1.0
MAX_SENSE_GAP_S = 60.0

# --- the law, batched: one definition for arrays and (by `scalar_forms`) for floats --------------
# A missing neighbour is has_* False with zeros in its components.


def ccw_xp(xp: Any, ax: Any, ay: Any, bx: Any, by: Any) -> Any:
    """CCW angle from ray a to ray b in [0, 2π); 0 when either is the zero vector."""
    angle = xp.arctan2(ax * by - ay * bx, ax * bx + ay * by)
    angle = xp.where(angle < 0.0, angle + TWO_PI, angle)
    return xp.where(angle >= TWO_PI, 0.0, angle)  # a tiny negative angle rounds to 2π: it is on the ray


def frame_xp(xp: Any, px: Any, py: Any, has_n: Any, dnx: Any, dny: Any, has_p: Any, dpx: Any, dpy: Any,
             eps: Any, gap_next: Any, gap_prev: Any) -> tuple[Any, Any, Any]:
    """Distance to the target and the radial unit vector e_r, regularised on the target: (rho, erx, ery).

    Off the target e_r = p/rho. Within eps of it (e_r is 0/0) the robot puts itself on the
    bisector of the CCW arc from P- to P+ (the whole circle when they coincide, as for
    N = 2); with one neighbour, where the goal gap puts it from that neighbour; with none, +x.
    A neighbour within eps of the target has no direction and counts as missing here.
    """
    rho = xp.hypot(px, py)
    off = rho >= eps
    safe = xp.where(off, rho, 1.0)
    erx, ery = px / safe, py / safe
    if xp.any(~off):
        ax, ay, bx, by = px + dnx, py + dny, px + dpx, py + dpy
        dir_n = has_n & ~(xp.hypot(ax, ay) < eps)
        dir_p = has_p & ~(xp.hypot(bx, by) < eps)
        theta_n, theta_p = xp.arctan2(ay, ax), xp.arctan2(by, bx)
        arc = (theta_n - theta_p) % TWO_PI
        arc = xp.where((arc == 0.0) | (arc >= TWO_PI), TWO_PI, arc)
        theta = xp.where(dir_n & dir_p, theta_p + 0.5 * arc,
                         xp.where(dir_n, theta_n - gap_next, theta_p + gap_prev))
        none = ~dir_n & ~dir_p
        erx = xp.where(off, erx, xp.where(none, 1.0, xp.cos(theta)))
        ery = xp.where(off, ery, xp.where(none, 0.0, xp.sin(theta)))
    return rho, erx, ery


def rates_xp(xp: Any, px: Any, py: Any, qx: Any, qy: Any, rho: Any, erx: Any, ery: Any,
             has_n: Any, dnx: Any, dny: Any, vnx: Any, vny: Any, has_p: Any, dpx: Any, dpy: Any, vpx: Any, vpy: Any,
             radius: Any, gap_next: Any, gap_prev: Any, k_r: Any, k_th: Any, k_w: Any, omega0: Any, eps: Any,
             vsx: Any, vsy: Any, dx: Any, dy: Any) -> tuple[Any, Any, Any, Any]:
    """The continuous-time law in the frame (rho, e_r) of `frame_xp`: (ux, uy, v*'x, v*'y).

    p, q are my position and velocity relative to the target (me minus target); dp, dv
    those of a neighbour relative to me (neighbour minus me). A missing neighbour drops its
    gap term from dA; with neither only k_w remains. vs is the state v*, d the feed-forward.
    """
    etx, ety = -ery, erx
    rho_div = xp.where(rho > eps, rho, eps)
    rho_dot = qx * erx + qy * ery
    omega = (px * qy - py * qx) / (rho_div * rho_div)
    eps2 = eps * eps

    sx, sy, wx, wy = px + dnx, py + dny, qx + vnx, qy + vny
    alpha_next = xp.where(has_n, ccw_xp(xp, erx, ery, sx, sy), 0.0)
    rate_next = xp.where(has_n, (sx * wy - sy * wx) / xp.maximum(sx * sx + sy * sy, eps2) - omega, 0.0)
    sx, sy, wx, wy = px + dpx, py + dpy, qx + vpx, qy + vpy
    alpha_prev = xp.where(has_p, ccw_xp(xp, sx, sy, erx, ery), 0.0)
    rate_prev = xp.where(has_p, omega - (sx * wy - sy * wx) / xp.maximum(sx * sx + sy * sy, eps2), 0.0)
    # Going CCW from me, P- comes before P+: the order is broken somewhere. Either the larger
    # angle wrapped past my ray (that neighbour is really 2π - larger clockwise of me, a small
    # negative angle), or P- and P+ are `excess` out of order between themselves, far from my
    # ray: as for N = 2, where they are one robot measured twice with different noise. Take the
    # smaller break; unwrapping the second case would throw a whole turn into dA. (2π - larger
    # < excess, written as either angle's test: 2π - a falls as a grows, rounding included.)
    excess = alpha_next + alpha_prev - TWO_PI
    wrap = has_n & has_p & (excess > WRAP_TOLERANCE_RAD) & (
        (TWO_PI - alpha_next < excess) | (TWO_PI - alpha_prev < excess))
    if xp.any(wrap):
        next_wraps = alpha_next >= alpha_prev
        alpha_next = xp.where(wrap & next_wraps, alpha_next - TWO_PI, alpha_next)
        alpha_prev = xp.where(wrap & ~next_wraps, alpha_prev - TWO_PI, alpha_prev)

    e_next = xp.where(has_n, alpha_next - gap_next, 0.0)
    e_prev = xp.where(has_p, alpha_prev - gap_prev, 0.0)
    gap_sum = gap_prev + gap_next
    d_alpha = (gap_prev * e_next - gap_next * e_prev) / gap_sum
    d_alpha_dot = (gap_prev * rate_next - gap_next * rate_prev) / gap_sum

    a_r = -k_r * k_r * (rho - radius) - 2.0 * k_r * rho_dot
    a_th = k_th * k_th * d_alpha + 2.0 * k_th * d_alpha_dot + k_w * (omega0 - omega)
    c_r = a_r - rho * omega * omega + rho * omega * omega0
    c_th = rho * a_th + (2.0 * omega - omega0) * rho_dot
    vdx, vdy = c_r * erx + c_th * etx, c_r * ery + c_th * ety
    swirl = omega0 * rho
    return dx + swirl * etx + vsx, dy + swirl * ety + vsy, vdx, vdy


def step_xp(xp: Any, t_ns: Any, tx: Any, ty: Any, tvx: Any, tvy: Any,
            has_n: Any, dnx: Any, dny: Any, vnx: Any, vny: Any, has_p: Any, dpx: Any, dpy: Any, vpx: Any, vpy: Any,
            known: Any, vcx: Any, vcy: Any, dob: Any,
            radius: Any, gap_next: Any, gap_prev: Any, k_r: Any, k_th: Any, k_w: Any, omega0: Any, eps: Any,
            tau: Any, limit: Any, has_t: Any, t_prev: Any, vsx: Any, vsy: Any, d0x: Any, d0y: Any,
            w0x: Any, w0y: Any) -> tuple[Any, ...]:
    """The discrete controller (see `step`) on one sense: (ux, uy, v*x, v*y, dx, dy, wx, wy,
    v*'x, v*'y, ok, first, advance).

    The sense: its time t_ns, the target relative to me (tx, ty, tvx, tvy), the neighbours
    (has, dp, dv) and, where `known` (feed-forward "known" and a broadcast target velocity),
    the target's velocity vc; `dob` the observer's mode. The state: has_t (a previous sense,
    at t_prev), v*, the observer's d and w. `ok` is False where the result is not finite (or
    beyond what a message may carry): that robot holds its previous command; `first` where
    the law restarted, `advance` where time moved forward.
    """
    px, py, qx, qy = -tx, -ty, -tvx, -tvy
    dt = xp.where(has_t, (t_ns - t_prev) * 1e-9, 0.0)
    # Back after a long silence (a partition, a lost router, a freeze), or a sense from far in
    # the past or future: one Euler step across the gap would be unstable (or wedge the clock),
    # so the law starts again from what it measures now.
    first = ~has_t | (dt > MAX_GAP_S) | (dt < -MAX_SENSE_GAP_S)
    dt = xp.where(first, 0.0, dt)
    advance = dt > 0.0  # a repeated or out-of-order sense neither integrates nor moves time back

    # d' = (w - q)/tau with w and q of the same age: q now answers the command held since.
    dx = xp.where(known, vcx, xp.where(dob & advance, d0x + dt * (w0x - qx) / tau, xp.where(dob & ~first, d0x, 0.0)))
    dy = xp.where(known, vcy, xp.where(dob & advance, d0y + dt * (w0y - qy) / tau, xp.where(dob & ~first, d0y, 0.0)))

    rho, erx, ery = frame_xp(xp, px, py, has_n, dnx, dny, has_p, dpx, dpy, eps, gap_next, gap_prev)
    # On the first step v* starts from the current velocity v_c + q (v_c unknown outside `known`: 0).
    swirl = omega0 * rho
    vsx = xp.where(first, (xp.where(known, vcx, 0.0) + qx) - dx - swirl * -ery, vsx)
    vsy = xp.where(first, (xp.where(known, vcy, 0.0) + qy) - dy - swirl * erx, vsy)

    ux, uy, vdx, vdy = rates_xp(xp, px, py, qx, qy, rho, erx, ery, has_n, dnx, dny, vnx, vny,
                                has_p, dpx, dpy, vpx, vpy, radius, gap_next, gap_prev, k_r, k_th, k_w, omega0, eps,
                                vsx, vsy, dx, dy)
    # Semi-implicit Euler: integrate v* with the rate of the freshest measurement (v*' does not
    # depend on v*, and u is v* plus terms of the measurement), one tick less of lag than using
    # the previous rate; measured closer to the continuous closed form.
    vsx = xp.where(advance, vsx + dt * vdx, vsx)
    vsy = xp.where(advance, vsy + dt * vdy, vsy)
    ux = xp.where(advance, ux + dt * vdx, ux)
    uy = xp.where(advance, uy + dt * vdy, uy)

    speed = xp.hypot(ux, uy)
    sat = (limit > 0.0) & (speed > limit)
    if xp.any(sat):
        scale = limit / speed * _SATURATION_SHRINK
        sx, sy = ux * scale, uy * scale
        # Anti-windup: v* takes what the applied command leaves after d + omega0 rho e_th.
        vsx = xp.where(sat, vsx + (sx - ux), vsx)
        vsy = xp.where(sat, vsy + (sy - uy), vsy)
        ux = xp.where(sat, sx, ux)
        uy = xp.where(sat, sy, uy)

    wx, wy = ux - dx, uy - dy
    # Finite, and within what a message may carry (so the world never refuses our command).
    ok = ((abs(ux) <= MAX_MAGNITUDE) & (abs(uy) <= MAX_MAGNITUDE) & (abs(vsx) <= MAX_MAGNITUDE)
          & (abs(vsy) <= MAX_MAGNITUDE) & (abs(dx) <= MAX_MAGNITUDE) & (abs(dy) <= MAX_MAGNITUDE)
          & (abs(wx) <= MAX_MAGNITUDE) & (abs(wy) <= MAX_MAGNITUDE) & (abs(vdx) <= MAX_MAGNITUDE)
          & (abs(vdy) <= MAX_MAGNITUDE))
    return ux, uy, vsx, vsy, dx, dy, wx, wy, vdx, vdy, ok, first, advance


_S = scalar_forms(globals(), [ccw_xp, frame_xp, rates_xp, step_xp])
_ccw_s, _frame_s, _rates_s, _step_s = _S["ccw_xp"], _S["frame_xp"], _S["rates_xp"], _S["step_xp"]


# --- the law for one robot, in floats ------------------------------------------------------------


def ccw(ax: float, ay: float, bx: float, by: float) -> float:
    """CCW angle from ray a to ray b in [0, 2π); 0 when either is the zero vector."""
    return _ccw_s(SCALAR, ax, ay, bx, by)


def frame(p: Vec2, dp_next: Vec2 | None, dp_prev: Vec2 | None, goal: Goal) -> tuple[float, Vec2]:
    """Distance to the target and the radial unit vector e_r, regularised on the target (`frame_xp`)."""
    dnx, dny = _ZERO if dp_next is None else dp_next
    dpx, dpy = _ZERO if dp_prev is None else dp_prev
    rho, erx, ery = _frame_s(SCALAR, p[0], p[1], dp_next is not None, dnx, dny, dp_prev is not None, dpx, dpy,
                             goal.eps_rho_m, goal.gap_next_rad, goal.gap_prev_rad)
    return rho, (erx, ery)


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
    rho, (erx, ery) = frame(p, dp_next, dp_prev, goal)
    has_n, has_p = dp_next is not None and dv_next is not None, dp_prev is not None and dv_prev is not None
    dnx, dny = dp_next if has_n and dp_next is not None else _ZERO
    vnx, vny = dv_next if has_n and dv_next is not None else _ZERO
    dpx, dpy = dp_prev if has_p and dp_prev is not None else _ZERO
    vpx, vpy = dv_prev if has_p and dv_prev is not None else _ZERO
    ux, uy, vdx, vdy = _rates_s(SCALAR, p[0], p[1], q[0], q[1], rho, erx, ery, has_n, dnx, dny, vnx, vny,
                                has_p, dpx, dpy, vpx, vpy, goal.radius_m, goal.gap_next_rad, goal.gap_prev_rad,
                                goal.k_r, goal.k_theta, goal.k_w, goal.omega0_rad_s, goal.eps_rho_m,
                                vstar[0], vstar[1], d[0], d[1])
    return (ux, uy), (vdx, vdy)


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
    nxt, prv = sense.next, sense.prev
    dnx, dny, vnx, vny = _ZERO4 if nxt is None else nxt
    dpx, dpy, vpx, vpy = _ZERO4 if prv is None else prv
    mode = goal.feedforward
    target_vel = sense.target_vel
    known = mode == "known" and target_vel is not None
    vcx, vcy = target_vel if known and target_vel is not None else _ZERO
    t_prev = state.t_ns
    vsx, vsy = state.vstar
    d0x, d0y = state.d
    w0x, w0y = state.w
    ux, uy, vsx, vsy, dx, dy, wx, wy, vdx, vdy, ok, first, advance = _step_s(
        SCALAR, sense.t_ns, tx, ty, tvx, tvy, nxt is not None, dnx, dny, vnx, vny, prv is not None, dpx, dpy, vpx, vpy,
        known, vcx, vcy, mode == "dob", goal.radius_m, goal.gap_next_rad, goal.gap_prev_rad, goal.k_r, goal.k_theta,
        goal.k_w, goal.omega0_rad_s, goal.eps_rho_m, goal.dob_tau_s, goal.max_speed_mps,
        t_prev is not None, 0 if t_prev is None else t_prev, vsx, vsy, d0x, d0y, w0x, w0y)
    if not ok:  # the previous command and state (after a restart, the fresh ones)
        return (_ZERO, LawState()) if first else (state.u, state)
    u = (ux, uy)
    t_ns = sense.t_ns if first or advance else t_prev
    return u, LawState(vstar=(vsx, vsy), d=(dx, dy), w=(wx, wy), vstar_dot=(vdx, vdy), u=u, t_ns=t_ns)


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
