"""Stair gait plans: the paper's phases (Feng et al., Fig. 4, Table III), made safe and extended.

One cycle takes the wearer from standing with the feet together on one level to
standing on the next. Every phase is a quintic in joint space between
two-link IK solutions of its end states, at rest at both ends (zero velocity and
acceleration). The hip is where the stance leg puts it: during single support
the stance foot is the anchor; while both feet are down, the leg that carries
the weight next is.

Departures from Table III, each forced by safety:
- The pre-landing points (t1 for the leading foot, t4 for the trailing one) are
  lifted by the clearance margin: at the table's height the sole would slide
  over the nosing at zero clearance.
- The leading foot reaches over its landing spot before it comes down (one via
  state between t1 and t2), so that the heel never crosses the nosing low.
- Where the table is silent (P_fl at t5) the trailing foot hovers over its
  landing spot, the clearance margin above it.
- A swing phase that would bring the sole nearer than the margin to an edge, or
  into the stairs, gets an apex via state at the worst point, raised until it clears.
Durations start from ``phase_time_s`` and stretch so no joint exceeds the speed
limit (the quintic time law peaks at 15/8 of its mean speed) or the acceleration
limit (accelerations fall as the square of the duration).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .kinematics import GaitError, Leg
from .plan import GaitPlan, Phase
from .quintic import peak_speed_factor, rest_to_rest
from .stairs import StairSpec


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
    phase_time_s: float = 0.6
    rate_hz: float = 500.0
    leg_length_m: float | None = None

    @property
    def foot_length_m(self) -> float:
        return self.heel_offset_m + self.toe_offset_m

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
            (self.phase_time_s > 0 and self.rate_hz > 0, "phase time and rate must be positive"),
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
    if w >= L:
        raise GaitError(f"step of {w * 1e3:.0f} mm is longer than the leg ({L * 1e3:.0f} mm)")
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
    """How far past a tread's edge the foot point lands: the heel the clearance margin and 5 mm beyond it.

    The 5 mm allow for the path between way-points straying by millimetres.
    """
    return p.clearance_margin_m + 0.005 + p.heel_offset_m


def _landing_x(edge_x: float, next_edge_x: float | None, p: GaitParams, step: int) -> float:
    """Foot point on a tread (:func:`landing_offset_m` past the edge), toe as far from the next edge.

    A foot that cannot keep the margin at both ends of its tread is refused, since
    it would have to lift off or land within the margin of an edge.
    """
    room = p.clearance_margin_m + 0.005
    x = edge_x + landing_offset_m(p)
    if next_edge_x is not None and x + p.toe_offset_m > next_edge_x - room:
        raise GaitError(f"step {step}: tread of {(next_edge_x - edge_x) * 1e3:.0f} mm is too short for a "
                        f"{p.foot_length_m * 1e3:.0f} mm foot with {p.clearance_margin_m * 1e3:.0f} mm from "
                        f"both edges (needs {(p.foot_length_m + 2 * room) * 1e3:.0f} mm)")
    return x


def plan_stairs(spec: StairSpec, params: GaitParams = GaitParams(), lead: str = "right") -> GaitPlan:
    """A safe joint-space plan over every step of ``spec``, from standing to standing on the last tread."""
    spec.validate()
    params.validate()
    if lead not in ("left", "right"):
        raise GaitError(f"leading leg must be left or right, got {lead!r}")
    edges = spec.edges()
    if edges[0, 0] < params.toe_offset_m + params.clearance_margin_m:
        raise GaitError(f"first {'riser' if spec.direction == 'ascending' else 'edge'} at "
                        f"{edges[0, 0] * 1e3:.0f} mm is closer than toe plus margin "
                        f"({(params.toe_offset_m + params.clearance_margin_m) * 1e3:.0f} mm)")
    ascending = spec.direction == "ascending"
    names = ASCENT_PHASES if ascending else DESCENT_PHASES
    phases: list[Phase] = []
    x0, z0, side = 0.0, 0.0, lead
    for i, rise in enumerate(spec.rises_m):
        # The tread ends where its run says: the next edge, or, past the last edge of a plan of one step of
        # several, the riser after it all the same. A landing (no run) has no far end.
        next_edge = edges[i, 0] + spec.runs_m[i] if spec.runs_m[i] is not None else None
        x1 = _landing_x(edges[i, 0], next_edge, params, i + 1)
        states = (_ascent_states if ascending else _descent_states)(x0, z0, x1, rise, side, params)
        for (name, role), a, b in zip(names, states[:-1], states[1:]):
            leg_side = {"lead": side, "trail": _other(side), "both": "both"}[role]
            # While both feet are down, the hip goes where the leading leg (taking the weight) puts it.
            phases.extend(_phase_with_clearance(f"step{i + 1}-{name}", leg_side, a, b, spec, params,
                                                side if role != "lead" else _other(side)))
        x0, z0, side = x1, states[-1].feet[side][1], _other(side)
    return GaitPlan.from_phases(phases, params, spec)


def _waypoints(a: _State, b: _State, leg: str, spec: StairSpec, p: GaitParams, attempt: int):
    """Hip (M, 2) and feet {side: (M, 2)} along a smooth path from a to b that keeps the swing sole clear.

    The swing foot rises to a safe height (the highest edge its sole passes over,
    plus the margin and some room, more on each ``attempt``) over the first part
    of the path, travels forward over the middle part and comes down onto b over
    the last: nearly straight up and down at the ends, corners rounded (C2
    rest-to-rest quintics), so that joint accelerations stay bounded. The hip moves along the
    straight line between its end states.
    """
    sigma = np.linspace(0.0, 1.0, 97)
    # The hip starts and stops gently along the path too: leaving a straight leg linearly would make the
    # knee grow as the square root of the path parameter, with an unbounded rate.
    blend = rest_to_rest(sigma)[:, None]
    hip = (1 - blend) * a.hip + blend * b.hip
    feet = {k: np.broadcast_to(v, hip.shape).copy() for k, v in a.feet.items()}
    if leg == "both":
        hip[-1] = b.hip
        return hip, feet
    fa, fb = a.feet[leg], b.feet[leg]
    lo = min(fa[0], fb[0]) - p.heel_offset_m
    hi = max(fa[0], fb[0]) + p.toe_offset_m
    edges = spec.edges()
    crossed = edges[(edges[:, 0] > lo) & (edges[:, 0] < hi)]
    room = 0.01 + 0.015 * attempt
    safe = max([fa[1], fb[1]] + [float(z) + p.clearance_margin_m + room for z in crossed[:, 1]])
    rise, travel = 0.4, 0.3 + 0.04 * attempt  # parts of the path for the lift and for the wait before moving
    up = rest_to_rest(sigma / rise)
    down = rest_to_rest((sigma - (1.0 - rise)) / rise)
    z = np.where(sigma <= 0.5, fa[1] + (safe - fa[1]) * up, safe + (fb[1] - safe) * down)
    x = fa[0] + (fb[0] - fa[0]) * rest_to_rest((sigma - travel) / (1.0 - 2.0 * travel))
    foot = np.stack([x, z], axis=1)
    foot[0], foot[-1] = fa, fb
    reach = p.L * (1.0 - 1e-9)
    dx = np.abs(hip[:, 0] - foot[:, 0])
    if (dx[1:-1] >= reach).any():
        k = 1 + int(np.argmax(dx[1:-1] >= reach))
        raise GaitError(f"the {leg} foot cannot reach {foot[k].round(3)} from the hip")
    # Only what cannot be reached is clamped (lowering the hip brings the stance foot nearer).
    inner = slice(1, -1)
    hip[inner, 1] = np.minimum(hip[inner, 1], foot[inner, 1] + np.sqrt(reach**2 - dx[inner] ** 2))
    hip[0], hip[-1] = a.hip, b.hip
    feet[leg] = foot
    return hip, feet


def _make_phase(name: str, leg: str, anchor: str, a: _State, b: _State, hip: np.ndarray, feet: dict,
                p: GaitParams) -> Phase:
    q = np.empty((len(hip), 4))
    for side, cols in (("left", slice(0, 2)), ("right", slice(2, 4))):
        try:
            q[:, cols] = p.leg.ik_many(feet[side] - hip)
        except GaitError as exc:
            raise GaitError(f"{a.label or 'a state'}..{b.label}: {side} foot {exc}") from None
    knots = np.linspace(0.0, 1.0, len(hip))
    phase = Phase(name=name, leg=leg, anchor=anchor, knots=knots, waypoints=q, duration=1.0,
                  feet_start={k: v.copy() for k, v in a.feet.items()},
                  feet_end={k: v.copy() for k, v in b.feet.items()},
                  label_start=a.label, label_end=b.label)
    # The time law peaks at 15/8 of the mean path speed: the duration that keeps every joint under
    # the limit, and at least phase_time_s.
    rate = float(np.max(np.abs(phase.path(np.linspace(0.0, 1.0, 20 * len(knots)), 1))))
    phase.duration = max(p.phase_time_s, 1.02 * peak_speed_factor() * rate / p.max_joint_speed_rad_s)
    # Accelerations scale as 1 / duration^2: stretch until the largest is within the limit.
    s = np.linspace(0.0, phase.duration, 30 * len(knots))
    peak = float(np.max(np.abs(phase.joints(s, 2))))
    if peak > p.max_joint_accel_rad_s2:
        phase.duration *= 1.02 * np.sqrt(peak / p.max_joint_accel_rad_s2)
    return phase


def _phase_with_clearance(name, leg, a, b, spec, p, anchor) -> list[Phase]:
    last = None
    for attempt in range(5):
        phase = _make_phase(name, leg, anchor, a, b, *_waypoints(a, b, leg, spec, p, attempt), p)
        if leg == "both":
            return [phase]
        clear = swing_clearance(phase, leg, spec, p)[0]
        if clear >= p.clearance_margin_m - 1e-6:
            return [phase]
        last = clear
    raise GaitError(f"{name}: the {leg} foot cannot clear the steps by {p.clearance_margin_m * 1e3:.0f} mm "
                    f"(best {last * 1e3:.1f} mm)")


def swing_clearance(phase: Phase, leg: str, spec: StairSpec, p: GaitParams, samples: int = 200):
    """Least distance (m) from the swing sole (heel to toe, held flat) to the step edges over the phase.

    Returns (clearance, foot x at the worst sample, (x, z) of the edge concerned);
    a sole that dips into the stairs anywhere gives a negative clearance. Lifting off
    and touching down on a tread is contact by design, not a collision.
    """
    s = np.linspace(0.0, phase.duration, samples)
    _, feet = phase.cartesian(s, p.leg)
    foot = feet[leg]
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
