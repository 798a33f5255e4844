"""Stair gait plans: the paper's phases (Feng et al., Fig. 4, Table III), made safe and extended.

One cycle takes the wearer from standing with the feet together on one level to
standing on the next, through the states of Table III. The hip is where the stance
leg puts it: during single support the stance foot is the anchor; while both feet
are down, the leg that carries the weight next is. Joint paths are the two-link IK
of smooth hip and foot paths (rest-to-rest quintics in the path parameter).

Departures from Table III, each forced by safety:
- The pre-landing points (t1 for the leading foot, t4 for the trailing one) are
  lifted by the clearance margin: at the table's height the sole would slide
  over the nosing at zero clearance. The swing foot passes over them at a safe
  height (the margin over every edge its sole passes, and some room), never
  lower than they are.
- The swing foot is over its landing spot before it comes down to the
  pre-landing height (t1', and t5 for the trailing foot, where the table is
  silent), so that the heel never crosses the nosing low.
- A swing whose sole would come nearer than the margin to an edge, or into the
  stairs, is raised and made to start forward later until it clears.

Departures for pace: from t2 to t3 the hip turns about the trailing foot on the
straight trailing leg (an inverted pendulum), not along the chord. The hip rises in
one go from t3 to t6 while the trailing foot swings (past t5's height at t5): the
stance knee extends as the trailing knee flexes, which then flexes less, and
straightens at the end with a smooth knee (see :class:`Curve`).

Timing: a step is three motions (the leading foot's swing, the weight's shift, the
trailing foot's swing), at rest only where a foot lands or the weight has settled;
each is timed by the fastest law along its path within the joint speed, acceleration
and jerk limits, each limit times ``speed`` (see :mod:`.timing`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .kinematics import GaitError, Leg
from .plan import GaitPlan, Motion, Phase
from .quintic import rest_to_rest
from .stairs import StairSpec
from .timing import OptimalLaw, limit_excess, lower_over, rest_to_rest_min_time, topp_grid


@dataclass(frozen=True)
class GaitParams:
    """Geometry, limits and timing of the planner (SI units)."""

    leg: Leg = field(default_factory=Leg)
    heel_offset_m: float = 0.04
    toe_offset_m: float = 0.14
    clearance_margin_m: float = 0.03
    hip_limits_rad: tuple[float, float] = (np.deg2rad(-20.0), np.deg2rad(110.0))
    knee_limits_rad: tuple[float, float] = (0.0, np.deg2rad(120.0))
    max_joint_speed_rad_s: float = 3.0
    max_joint_accel_rad_s2: float = 30.0
    max_joint_jerk_rad_s3: float = 500.0
    speed: float = 1.0
    rate_hz: float = 500.0
    leg_length_m: float | None = None

    @property
    def foot_length_m(self) -> float:
        return self.heel_offset_m + self.toe_offset_m

    @property
    def limits(self) -> tuple[float, float, float]:
        """Joint speed, acceleration and jerk limits at the speed setting (each limit times ``speed``)."""
        f = self.speed
        return self.max_joint_speed_rad_s * f, self.max_joint_accel_rad_s2 * f, self.max_joint_jerk_rad_s3 * f

    @property
    def L(self) -> float:  # noqa: N802 - the paper's symbol
        return self.leg.length if self.leg_length_m is None else self.leg_length_m

    def validate(self) -> None:
        checks = [
            (self.leg.l1 > 0 and self.leg.l2 > 0, f"segment lengths must be positive ({self.leg})"),
            (self.heel_offset_m >= 0 and self.toe_offset_m > 0, "heel and toe offsets must be >= 0 and > 0"),
            (self.clearance_margin_m > 0, "clearance margin must be positive"),
            (self.max_joint_speed_rad_s > 0, "joint speed limit must be positive"),
            (self.max_joint_accel_rad_s2 > 0, "joint acceleration limit must be positive"),
            (self.max_joint_jerk_rad_s3 > 0, "joint jerk limit must be positive"),
            (0.1 <= self.speed <= 1.0, f"speed must be a fraction of the limits from 0.1 to 1.0, got {self.speed}"),
            (self.rate_hz > 0, "rate must be positive"),
            (0 < self.L <= self.leg.length + 1e-12, f"leg length L must be in (0, l1 + l2], got {self.L}"),
            (self.hip_limits_rad[0] < self.hip_limits_rad[1] and self.knee_limits_rad[0] < self.knee_limits_rad[1],
             "joint limits must be increasing intervals"),
        ]
        for ok, why in checks:
            if not ok:
                raise GaitError(why)


@dataclass
class _State:
    hip: np.ndarray
    feet: dict[str, np.ndarray]
    label: str = ""

    def moved(self, label: str = "", hip=None, **feet) -> _State:
        new = {k: v.copy() for k, v in self.feet.items()}
        for k, v in feet.items():
            new[k] = np.asarray(v, float)
        return _State(self.hip.copy() if hip is None else np.asarray(hip, float), new, label)


def _other(side: str) -> str:
    return "left" if side == "right" else "right"


def _ascent_states(x0: float, z0: float, x1: float, rise: float, lead: str, p: GaitParams) -> list[_State]:
    """Table III (t0..t6, with t1' between t1 and t2) for one step up, feet together at (x0, z0)."""
    L, eps, m, trail = p.L, p.foot_length_m, p.clearance_margin_m, _other(lead)
    w, z1 = x1 - x0, z0 + rise
    reach = float(np.hypot(w, L - rise))
    if reach > L * (1 - 1e-9):
        # The leading foot lands with the stance leg straight under the hip (t2): its spot must be in reach.
        raise GaitError(f"the landing spot {w * 1e3:.0f} mm ahead and {rise * 1e3:.0f} mm up is "
                        f"{reach * 1e3:.0f} mm from the standing hip, beyond the leg's {L * 1e3:.0f} mm: "
                        f"the riser must be at most {(np.sqrt(L**2 - (L - rise) ** 2) - landing_offset_m(p)) * 1e3:.0f}"
                        f" mm ahead of the standing foot")
    # t3 puts the hip over the leading foot with the trailing leg straight; where that would extend the
    # trailing hip past its limit, the hip stops a degree short of it.
    reach_back = L * np.sin(max(0.0, -p.hip_limits_rad[0] - np.deg2rad(1.0)))
    hip3_x = x0 + min(w, reach_back) if p.hip_limits_rad[0] < 0 else x0
    hip3 = np.sqrt(L**2 - (hip3_x - x0) ** 2)
    s0 = _State(np.array([x0, z0 + L]), {lead: np.array([x0, z0]), trail: np.array([x0, z0])}, "t0")
    s1 = s0.moved("t1", **{lead: [x1 - eps, z1 + m]})
    s1b = s1.moved("t1'", **{lead: [x1, z1 + m]})
    s2 = s1b.moved("t2", **{lead: [x1, z1]})
    s3 = s2.moved("t3", hip=[hip3_x, z0 + hip3])
    s4 = s3.moved("t4", **{trail: [x1 - eps, z1 + m]})
    s5 = s4.moved("t5", hip=[x1, z0 + 2.0 / 3.0 * rise + hip3], **{trail: [x1, z1 + m]})
    s6 = s5.moved("t6", hip=[x1, z1 + L], **{trail: [x1, z1]})
    return [s0, s1, s1b, s2, s3, s4, s5, s6]


ASCENT_PHASES = [("lead-swing", "lead"), ("lead-over", "lead"), ("lead-place", "lead"), ("weight-shift", "both"),
                 ("trail-swing", "trail"), ("rise", "trail"), ("trail-place", "trail")]
DESCENT_PHASES = [("lead-swing", "lead"), ("lead-place", "lead"), ("weight-shift", "both"), ("trail-swing", "trail"),
                  ("trail-place", "trail")]


def _descent_states(x0: float, z0: float, x1: float, rise: float, lead: str, p: GaitParams) -> list[_State]:
    """One step down: lead foot over the edge onto the lower tread (stance knee flexing), then the trail."""
    L, m, trail = p.L, p.clearance_margin_m, _other(lead)
    w, z1 = x1 - x0, z0 - rise
    reach = 0.985 * L
    if w / 2 >= reach or w >= reach:
        raise GaitError(f"step of {w * 1e3:.0f} mm is too long for the leg")
    hip_low = np.array([x0 + w / 2, z1 + np.sqrt(reach**2 - (w / 2) ** 2)])
    hip_over = np.array([x1, min(z0 + np.sqrt(reach**2 - w**2), z1 + reach)])
    d0 = _State(np.array([x0, z0 + L]), {lead: np.array([x0, z0]), trail: np.array([x0, z0])}, "d0")
    d1 = d0.moved("d1", hip=hip_low, **{lead: [x1, z1 + m]})
    d2 = d1.moved("d2", **{lead: [x1, z1]})
    d3 = d2.moved("d3", hip=hip_over)
    d4 = d3.moved("d4", hip=[x1, z1 + m + 0.97 * L - m], **{trail: [x1, z1 + m]})
    d5 = d4.moved("d5", hip=[x1, z1 + L], **{trail: [x1, z1]})
    return [d0, d1, d2, d3, d4, d5]


def landing_offset_m(p: GaitParams) -> float:
    """How far past a tread's edge the foot point lands: the heel the clearance margin past it."""
    return p.clearance_margin_m + p.heel_offset_m


def _landing_x(edge_x: float, next_edge_x: float | None, p: GaitParams, step: int) -> float:
    """Foot point on a tread, the heel the margin past its edge; the toe must stay the margin from the far end.

    One rule for every tread, of one step or of several, up or down: the sole keeps the
    clearance margin from both ends of the tread it stands on, so the tread needs the
    foot's length plus twice the margin.
    """
    m = p.clearance_margin_m
    x = edge_x + landing_offset_m(p)
    if next_edge_x is not None and x + p.toe_offset_m > next_edge_x - m + 1e-9:
        run, foot = (next_edge_x - edge_x) * 1e3, p.foot_length_m * 1e3
        raise GaitError(f"step {step}: tread of {run:.0f} mm is too short for a {foot:.0f} mm foot with "
                        f"{m * 1e3:.0f} mm from both edges (needs {foot:.0f} + 2 x {m * 1e3:.0f} = "
                        f"{foot + 2e3 * m:.0f} mm)")
    return x


def plan_stairs(spec: StairSpec, params: GaitParams = GaitParams(), lead: str = "right") -> GaitPlan:
    """A safe joint-space plan over every step of ``spec``, from standing to standing on the last tread."""
    spec.validate()
    params.validate()
    if lead not in ("left", "right"):
        raise GaitError(f"leading leg must be left or right, got {lead!r}")
    edges = spec.edges()
    if edges[0, 0] < params.toe_offset_m + params.clearance_margin_m - 1e-9:
        raise GaitError(f"first {'riser' if spec.direction == 'ascending' else 'edge'} at "
                        f"{edges[0, 0] * 1e3:.0f} mm is closer than toe plus margin "
                        f"({params.toe_offset_m * 1e3:.0f} + {params.clearance_margin_m * 1e3:.0f} = "
                        f"{(params.toe_offset_m + params.clearance_margin_m) * 1e3:.0f} mm)")
    ascending = spec.direction == "ascending"
    phases: list[Phase] = []
    x0, z0, side = 0.0, 0.0, lead
    for i, rise in enumerate(spec.rises_m):
        # The tread ends where its run says: the next edge, or, past the last edge of a plan of one step of
        # several, the riser after it all the same. A landing (no run) has no far end.
        next_edge = edges[i, 0] + spec.runs_m[i] if spec.runs_m[i] is not None else None
        x1 = _landing_x(edges[i, 0], next_edge, params, i + 1)
        states = (_ascent_states if ascending else _descent_states)(x0, z0, x1, rise, side, params)
        step = _step_phases(states, ascending, side, spec, params, i + 1)
        for ph in step:
            if ph.index == 0:
                time_motion(ph.owner, params)
        phases.extend(step)
        x0, z0, side = x1, states[-1].feet[side][1], _other(side)
    return GaitPlan.from_phases(phases, params, spec)


def time_motion(m: Motion, p: GaitParams, per_unit: int = 160) -> None:
    """Give ``m`` its time law: the fastest TOPP-RA law within the limits at ``p.speed``, averaged (see
    :mod:`.timing`), checked every millisecond and tightened where the average exceeds a limit."""
    v, a, j = p.limits
    u = np.linspace(0.0, m.length, m.length * per_unit + 1)
    _, dq, ddq, dddq = m.path(u, 3)
    with np.errstate(divide="ignore"):
        # Speed, and the jerk of passing where the path's first derivative vanishes, bound du/dt.
        bound = np.minimum((v / np.abs(dq)) ** 2, (JERK_SHARE * j / np.abs(dddq)) ** (2.0 / 3.0))
    # Where the path barely moves the joints nothing else bounds the law, whose sudden changes the
    # average would carry to where the joints move fast.
    xmax = np.minimum(bound.min(axis=1), PATH_RATE_MAX**2)
    # A joint ramping to more than sqrt(v j) of acceleration with at most j of jerk would pass the speed limit
    # before the ramp is done: the law plans with what can be reached, and its average (the jerk's window)
    # stays as short as that. The check below holds the motion to the limits themselves.
    a_law = min(a, float(np.sqrt(v * j)))
    # The path acceleration bound as one more joint: |a / PATH_ACCEL_MAX * d2u/dt2| <= a.
    extra = np.full((len(u), 1), a_law / PATH_ACCEL_MAX)
    dq_x, ddq_x = np.hstack([dq, extra]), np.hstack([ddq, np.zeros_like(extra)])
    window = SMOOTHING * a_law / j
    dt = 1.0 / p.rate_hz
    for _ in range(TIGHTEN_ROUNDS):
        x = topp_grid(dq_x, ddq_x, xmax, float(u[1] - u[0]), TOPP_ACCEL_SHARE * a_law)
        m.law = OptimalLaw(u, x, window)
        _whole_samples(m.law, dt)
        t, f = _excess(m, v, a, j, dt)
        if f.max() <= 1.0:
            return
        # The average carries the speed of a stretch where it is free to where it is not: where a limit is
        # exceeded, lower the speed allowed over the stretch the average took it from, and plan again.
        bad = f > 1.0
        lo_i = np.searchsorted(u, m.law.raw_u(t[bad] / m.law.stretch - window), side="left")
        hi_i = np.searchsorted(u, m.law.raw_u(t[bad] / m.law.stretch), side="right")
        scale = np.ones(len(u))
        lower_over(scale, lo_i - 1, hi_i + 1, (0.99 / f[bad]) ** 2)
        xmax = np.where(scale < 1.0, np.minimum(xmax, x * scale), xmax)
    # What is left over a limit goes by stretching time (speed by the stretch, acceleration by its
    # square, jerk by its cube: f is already the speed's share), with a margin growing each round: the
    # samples move as the motion stretches, and by f alone a sampled jerk came back over its limit.
    for k in range(6):
        m.law.stretch *= float(f.max()) * (1.0 + 0.002 * (k + 1))
        _whole_samples(m.law, dt)
        t, f = _excess(m, v, a, j, dt)
        if f.max() <= 1.0:
            return
    raise GaitError(f"no timing of {m.length} motion within the limits")  # pragma: no cover


def _whole_samples(law: OptimalLaw, dt: float) -> None:
    """Stretch ``law`` (by less than a sample) to last a whole number of control periods ``dt``, so that
    the plan's samples fall where the motion was checked."""
    law.stretch *= np.ceil(law.duration / dt - 1e-9) * dt / law.duration


def _excess(m: Motion, v: float, a: float, j: float, dt: float):
    """The motion's sample times (every ``dt``, its duration a whole number of them) and, at each, how much
    slower it must go there to keep every limit (see :func:`.timing.limit_excess`)."""
    n = int(round(m.duration / dt)) + 1
    h, d1 = m.rate_table()
    f = np.empty(n)
    limit_excess(*m.law.arrays(), d1, h, dt, v, a, j, f)
    return np.arange(n) * dt, f


TIGHTEN_ROUNDS = 8
TOPP_ACCEL_SHARE = 0.9   # of the acceleration limit, for TOPP-RA (the average adds a little)
JERK_SHARE = 1.0         # of the jerk limit, for the jerk of passing where the path's derivative vanishes
PATH_RATE_MAX = 12.0     # du/dt, 1/s (a phase takes at least 1/12 s)
PATH_ACCEL_MAX = 150.0   # d2u/dt2, 1/s^2
# The window of the law's moving average, times acceleration over jerk: the jerk of a jump from -a to a.
SMOOTHING = 1.5
# The swing foot's curve: the room over the margin, the part of the path spent rising (and coming down),
# how much earlier than the end of the rise it starts forward, and how much of the fall by the room it may
# have done before it is over its landing spot.
ROOM_M = 0.01
UP_END = 0.45
UP_END_ASCENT = 0.5
LEAD = 0.3
LAG_SHARE = 0.95


def lower_bound_s(m: Motion, p: GaitParams) -> float:
    """A lower bound on any rest-to-rest timing of ``m``'s path within the limits: its slowest joint
    moving its net distance with a jerk-limited profile, or its total travel at the speed limit."""
    v, a, j = p.limits
    q = m.path(np.linspace(0.0, m.length, m.length * 400 + 1), 0)[0]
    travel = np.abs(np.diff(q, axis=0)).sum(axis=0)
    net = np.abs(q[-1] - q[0])
    return max(max(rest_to_rest_min_time(float(d), v, a, j) for d in net), float(travel.max()) / v)


def _r2r_inverse(y: float) -> float:
    """tau in [0, 1] with rest_to_rest(tau) = y (monotone: bisection)."""
    y = min(max(y, 0.0), 1.0)
    lo, hi = 0.0, 1.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if mid**3 * (10.0 + mid * (6.0 * mid - 15.0)) < y:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _knot_blend(knots: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each sigma, the knot interval it is in and the rest-to-rest blend across it (0 to 1)."""
    k = np.clip(np.searchsorted(knots, sigma, side="right") - 1, 0, len(knots) - 2)
    return k, rest_to_rest((sigma - knots[k]) / np.maximum(knots[k + 1] - knots[k], 1e-12))


@dataclass(frozen=True)
class Curve:
    """Hip and feet along one motion, sigma in [0, 1] (the motion's path parameter u).

    The hip passes through ``hips`` (K, 2) at ``knots`` (K,), a rest-to-rest quintic between
    each two. The swing foot (``leg``; "both": none) rises from ``fa`` to ``safe`` over
    [0, up_end], travels from ``fa`` x to ``fb`` x over [x_start, x_end] and comes down to ``fb``
    over [down_start, 1]: the windows overlap, so it never stops on the way, and every
    coordinate is C2 in sigma. The hip is lowered only where the swing foot could not
    be reached from it. With a ``pivot`` (both feet down), the hip passes through ``hips`` at
    ``knots`` in polar coordinates about it (angle and distance blended): a leg straight from
    the pivot at both ends stays straight and turns about its foot, and as ``straight_leg``
    its joints are those of a straight leg (knee 0, not the rounding of its length).
    """

    knots: tuple
    hips: np.ndarray
    feet: dict
    leg: str
    fa: np.ndarray | None = None
    fb: np.ndarray | None = None
    safe: float = 0.0
    up_end: float = 0.35
    x_start: float = 0.2
    x_end: float = 0.7
    down_start: float = 0.65
    reach: float = 1.0
    knots_z: tuple | None = None   # the hip's height through hips_z at these (eased out), if not through hips
    hips_z: np.ndarray | None = None
    pivot: np.ndarray | None = None

    straight_leg: str | None = None

    def __post_init__(self):
        if self.pivot is not None and self.leg != "both":
            raise ValueError(f"a hip turning about a pivot is for both feet down, not a {self.leg} swing")
        if self.straight_leg is not None and (self.pivot is None
                                              or not np.array_equal(self.feet[self.straight_leg], self.pivot)):
            raise ValueError(f"the straight {self.straight_leg} leg must have its foot at the pivot")

    def at(self, sigma) -> tuple[np.ndarray, dict]:
        sigma = np.clip(np.atleast_1d(np.asarray(sigma, float)), 0.0, 1.0)
        if self.pivot is not None:
            return self._about_pivot(sigma)
        hip = np.empty((len(sigma), 2))
        for c in (0, 1):
            knots = np.asarray(self.knots if self.knots_z is None or c == 0 else self.knots_z)
            values = self.hips[:, c] if self.knots_z is None or c == 0 else self.hips_z
            k, blend = _knot_blend(knots, sigma)
            if c == 1 and self.knots_z is not None:
                # The stance leg straightens under the hip at the end. Blended by 1 - (1 - b)^2, its shortfall
                # from straight goes as (1 - u)^6 and its knee as (1 - u)^3, at rest; blended by b, the knee
                # would go as (1 - u)^1.5, with an unbounded acceleration the timing must creep through.
                blend = 1.0 - (1.0 - blend) ** 2
            hip[:, c] = values[k] + blend * (values[k + 1] - values[k])  # exactly values[k] where it stays
        feet = {side: np.broadcast_to(v, hip.shape) for side, v in self.feet.items()}
        if self.leg == "both":
            return hip, feet
        fa, fb, safe = self.fa, self.fb, self.safe
        up = rest_to_rest(sigma / self.up_end)
        down = rest_to_rest((sigma - self.down_start) / (1.0 - self.down_start))
        z = np.where(sigma < self.down_start, fa[1] + (safe - fa[1]) * up, safe + (fb[1] - safe) * down)
        x = fa[0] + (fb[0] - fa[0]) * rest_to_rest((sigma - self.x_start) / (self.x_end - self.x_start))
        # Only what cannot be reached is lowered (lowering the hip brings the stance foot nearer).
        dx = np.minimum(np.abs(hip[:, 0] - x), self.reach)
        hip[:, 1] = np.minimum(hip[:, 1], z + np.sqrt(self.reach**2 - dx**2))
        feet = dict(feet)
        feet[self.leg] = np.stack([x, z], axis=1)
        return hip, feet

    def _about_pivot(self, sigma: np.ndarray) -> tuple[np.ndarray, dict]:
        rel = self.hips - self.pivot
        angle, dist = np.arctan2(rel[:, 0], rel[:, 1]), np.hypot(rel[:, 0], rel[:, 1])
        k, blend = _knot_blend(np.asarray(self.knots), sigma)
        a = angle[k] + blend * (angle[k + 1] - angle[k])
        r = dist[k] + blend * (dist[k + 1] - dist[k])
        hip = self.pivot + r[:, None] * np.stack([np.sin(a), np.cos(a)], axis=1)
        return hip, {side: np.broadcast_to(v, hip.shape) for side, v in self.feet.items()}

    def sigma_at_x(self, x: float) -> float:
        """Where the swing foot is at ``x`` (between fa and fb)."""
        f = (x - self.fa[0]) / (self.fb[0] - self.fa[0])
        return self.x_start + (self.x_end - self.x_start) * _r2r_inverse(f)

    def sigma_coming_down_at(self, z: float) -> float:
        """Where the swing foot, coming down, is at height ``z``."""
        return self.down_start + (1.0 - self.down_start) * _r2r_inverse((self.safe - z) / (self.safe - self.fb[1]))


def _swing(fa, fb, feet, leg, hips_at, spec: StairSpec, p: GaitParams, attempt: int) -> Curve:
    """The swing curve from ``fa`` to ``fb``: the safe height is the highest of the ends and of the edges the
    sole passes over plus the margin, and some room (more on each ``attempt``); the foot starts forward
    while still rising (less so on each attempt) and is over its landing spot before it comes down below
    that height. ``hips_at(curve)`` gives the hip's (knots, hips) once the curve is known."""
    lo = min(fa[0], fb[0]) - p.heel_offset_m
    hi = max(fa[0], fb[0]) + p.toe_offset_m
    edges = spec.edges()
    crossed = edges[(edges[:, 0] > lo) & (edges[:, 0] < hi)]
    base = max([fa[1], fb[1]] + [float(z) + p.clearance_margin_m for z in crossed[:, 1]])
    room = ROOM_M + 0.01 * attempt
    safe = base + room
    # Going up the foot must rise further before it may go forward.
    up_end = UP_END_ASCENT if fb[1] > fa[1] else UP_END
    down_start = 1.0 - up_end
    # Over fb by the time it has come down by the room: x ends where the fall is LAG_SHARE of that.
    x_end = down_start + (1.0 - down_start) * _r2r_inverse(room / (safe - fb[1])) * LAG_SHARE
    x_start = max(0.02, up_end - max(0.0, LEAD - 0.05 * attempt))
    fa, fb = np.asarray(fa, float), np.asarray(fb, float)
    shape = (fa, fb, safe, up_end, x_start, x_end, down_start, p.L)
    hip = hips_at(Curve((0.0, 1.0), np.zeros((2, 2)), feet, leg, *shape))
    knots, hips = hip[:2]
    z = (tuple(hip[2]), np.asarray(hip[3], float)) if len(hip) > 2 else (None, None)
    return Curve(tuple(knots), np.asarray(hips, float), feet, leg, *shape, *z)


def _clear_swing(name: str, make, spec: StairSpec, p: GaitParams) -> Curve:
    """The first curve from ``make(attempt)`` whose sole keeps the margin from every edge."""
    last = None
    for attempt in range(6):
        curve = make(attempt)
        hip, feet = curve.at(np.linspace(0.0, 1.0, 400))
        dx = np.abs(hip[:, 0] - feet[curve.leg][:, 0])
        if (dx[1:-1] >= curve.reach - 1e-12).any():
            k = 1 + int(np.argmax(dx[1:-1] >= curve.reach - 1e-12))
            raise GaitError(f"{name}: the {curve.leg} foot cannot reach {feet[curve.leg][k].round(3)} from the hip")
        clear = sole_clearance(feet[curve.leg], spec, p)[0]
        if clear >= p.clearance_margin_m - 1e-6:
            return curve
        last = clear
    raise GaitError(f"{name}: the {curve.leg} foot cannot clear the steps by {p.clearance_margin_m * 1e3:.0f} mm "
                    f"(best {last * 1e3:.1f} mm)")


def _phases_of(motion: Motion, names, legs, anchor, splits, labels, step) -> list[Phase]:
    """The phases of ``motion`` between the path parameters ``splits`` (0, ..., 1), with their end states."""
    curve = motion.paths[0]
    hips, feet = curve.at(np.asarray(splits, float))
    for side in ("left", "right"):
        try:
            motion.leg.ik_many(feet[side] - hips)
        except GaitError as exc:
            raise GaitError(f"{names[0]}: {side} foot {exc}") from None
    out = []
    for k, (name, leg) in enumerate(zip(names, legs)):
        out.append(Phase(name=name, leg=leg, anchor=anchor, path=curve,
                         feet_start={s: feet[s][k].copy() for s in feet},
                         feet_end={s: feet[s][k + 1].copy() for s in feet},
                         label_start=labels[k], label_end=labels[k + 1], step=step, owner=motion, index=k,
                         u_start=float(splits[k]), u_end=float(splits[k + 1])))
    return out


def _step_phases(states: list[_State], ascending: bool, lead: str, spec: StairSpec, p: GaitParams,
                 step: int) -> list[Phase]:
    """The step's phases as three motions: the leading foot's swing, the weight's shift, the trailing foot's."""
    trail = _other(lead)
    name = f"step{step}-"
    m = p.clearance_margin_m
    if ascending:
        s0, _s1, _s1b, s2, s3, _s4, s5, s6 = states
        x1, z1 = s2.feet[lead]
        eps = p.foot_length_m
        lead_curve = _clear_swing(name + "lead-swing", lambda att: _swing(
            s0.feet[lead], s2.feet[lead], s0.feet, lead, lambda c: ((0.0, 1.0), [s0.hip, s0.hip]), spec, p, att),
            spec, p)
        m1 = Motion([lead_curve], p.leg)
        sp1 = [0.0, lead_curve.sigma_at_x(x1 - eps), lead_curve.sigma_coming_down_at(z1 + m), 1.0]
        out = _phases_of(m1, [name + "lead-swing", name + "lead-over", name + "lead-place"], [lead] * 3, trail,
                         sp1, ["t0", "t1", "t1'", "t2"], step)
        # The trailing leg, straight at t2 and t3, stays straight and turns about its foot: along the chord
        # it would bend and straighten again, a knee angle with unbounded acceleration at both ends that
        # the timing must creep through.
        m2 = Motion([Curve((0.0, 1.0), np.array([s2.hip, s3.hip]), s2.feet, "both", pivot=s2.feet[trail],
                           straight_leg=trail)], p.leg)
        out += _phases_of(m2, [name + "weight-shift"], ["both"], lead, [0.0, 1.0], ["t2", "t3"], step)

        def trail_hips(c):
            # Forward to over the leading foot from t4 to t5, and up in one go from t3 to t6: the stance
            # knee extends while the trailing foot swings, which is past t5's height at t5.
            k4, k5 = c.sigma_at_x(x1 - eps), c.sigma_coming_down_at(z1 + m)
            return (0.0, k4, k5, 1.0), [s3.hip, s3.hip, s5.hip, s6.hip], (0.0, 1.0), [s3.hip[1], s6.hip[1]]

        trail_curve = _clear_swing(name + "trail-swing", lambda att: _swing(
            s3.feet[trail], s6.feet[trail], s3.feet, trail, trail_hips, spec, p, att), spec, p)
        m3 = Motion([trail_curve], p.leg)
        out += _phases_of(m3, [name + "trail-swing", name + "rise", name + "trail-place"], [trail] * 3, lead,
                          list(trail_curve.knots), ["t3", "t4", "t5", "t6"], step)
        return out
    d0, _d1, d2, d3, d4, d5 = states
    x1, z1 = d2.feet[lead]

    def lead_hips(c):
        return (0.0, c.sigma_coming_down_at(z1 + m), 1.0), [d0.hip, d2.hip, d2.hip]

    lead_curve = _clear_swing(name + "lead-swing", lambda att: _swing(
        d0.feet[lead], d2.feet[lead], d0.feet, lead, lead_hips, spec, p, att), spec, p)
    m1 = Motion([lead_curve], p.leg)
    out = _phases_of(m1, [name + "lead-swing", name + "lead-place"], [lead] * 2, trail, list(lead_curve.knots),
                     ["d0", "d1", "d2"], step)
    m2 = Motion([Curve((0.0, 1.0), np.array([d2.hip, d3.hip]), d2.feet, "both")], p.leg)
    out += _phases_of(m2, [name + "weight-shift"], ["both"], lead, [0.0, 1.0], ["d2", "d3"], step)

    def trail_hips(c):
        k4 = c.sigma_coming_down_at(z1 + m)
        if d3.hip[1] <= d5.hip[1]:
            # Straight up to standing while the trailing foot swings (passing d4's height or above).
            return (0.0, k4, 1.0), [d3.hip, d4.hip, d5.hip], (0.0, 1.0), [d3.hip[1], d5.hip[1]]
        return (0.0, k4, 1.0), [d3.hip, d4.hip, d5.hip]

    trail_curve = _clear_swing(name + "trail-swing", lambda att: _swing(
        d3.feet[trail], d5.feet[trail], d3.feet, trail, trail_hips, spec, p, att), spec, p)
    m3 = Motion([trail_curve], p.leg)
    out += _phases_of(m3, [name + "trail-swing", name + "trail-place"], [trail] * 2, lead,
                      list(trail_curve.knots), ["d3", "d4", "d5"], step)
    return out


def sole_clearance(foot: np.ndarray, spec: StairSpec, p: GaitParams):
    """Least distance (m) from the sole (heel to toe, held flat) of a foot at points ``foot`` (n, 2) to the
    step edges; (clearance, foot x at the worst point, (x, z) of the edge concerned). A sole that dips
    into the stairs gives a negative clearance; lifting off and touching down on a tread is contact by
    design, not a collision."""
    edges = spec.edges()
    sole = np.linspace(-p.heel_offset_m, p.toe_offset_m, 12)
    xs = foot[:, :1] + sole[None, :]                                    # (samples, sole points)
    dip = np.min(foot[:, 1:2] - spec.surface(xs), axis=1)               # height above the stairs
    # Distance from every edge corner to the (flat) sole segment at every sample.
    ex, ez = edges[:, 0][None, :], edges[:, 1][None, :]
    dx = np.clip(ex, xs[:, :1], xs[:, -1:]) - ex
    dist = np.hypot(dx, foot[:, 1:2] - ez)                              # (samples, edges)
    clear = np.where(dip < -1e-6, dip, dist.min(axis=1))
    k = int(np.argmin(clear))
    near = int(np.argmin(dist[k]))
    return float(clear[k]), float(foot[k, 0]), (float(edges[near, 0]), float(edges[near, 1]))


def swing_clearance(phase: Phase, leg: str, spec: StairSpec, p: GaitParams, samples: int = 200):
    """:func:`sole_clearance` of the swing foot over a timed phase, from its joint angles (forward kinematics)."""
    s = np.linspace(0.0, phase.duration, samples)
    _, feet = phase.cartesian(s, p.leg)
    return sole_clearance(feet[leg], spec, p)
