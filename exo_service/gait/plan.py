"""A gait plan: joint trajectories sampled at the control rate, cheap to query by time."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .kinematics import GaitError, Leg
from .pchip import Pchip
from .quintic import rest_to_rest

JOINTS = ("left_hip", "left_knee", "right_hip", "right_knee")
_SIDE_JOINTS = {"left": slice(0, 2), "right": slice(2, 4)}


@dataclass
class Phase:
    """One phase: a path in joint space through IK way-points, timed by a rest-to-rest quintic.

    The path q(u), u in [0, 1] the geometric path parameter, interpolates the
    way-points (``waypoints`` (M, 4) at ``knots`` (M,)) monotonically (PCHIP); the
    time law u(t) = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = t / duration, is the paper's
    quintic, at rest (zero velocity and acceleration) at both ends, so every phase
    boundary is C2. Lifting a straight leg makes the knee grow as u^1.5, which the
    time law turns into tau^4.5: smooth. ``leg`` swings ("both": both feet down);
    the hip is placed by the ``anchor`` leg, whose foot stays put.
    """

    name: str
    leg: str
    anchor: str
    knots: np.ndarray
    waypoints: np.ndarray
    duration: float
    feet_start: dict
    feet_end: dict
    label_start: str = ""
    label_end: str = ""
    t_start: float = 0.0
    coeffs: Pchip = field(init=False)

    def __post_init__(self) -> None:
        # Monotone between way-points: never overshoots one (a straight knee must not bend past 0).
        self.coeffs = Pchip(self.knots, self.waypoints)

    @property
    def q_start(self) -> np.ndarray:
        return self.waypoints[0]

    @property
    def q_end(self) -> np.ndarray:
        return self.waypoints[-1]

    def path(self, u, derivative: int = 0) -> np.ndarray:
        """q(u) (or its first or second derivative in u), (len(u), 4)."""
        u = np.clip(np.atleast_1d(np.asarray(u, float)), 0.0, 1.0)
        return self.coeffs(u, derivative)

    def joints(self, s, derivative: int = 0) -> np.ndarray:
        """Joint angles (or rates, accelerations) at phase-local times ``s``, (len(s), 4)."""
        return self.motion(s, derivative)[derivative]

    def motion(self, s, upto: int = 1) -> list[np.ndarray]:
        """[angles, rates, accelerations][:upto + 1] at phase-local times ``s``, each (len(s), 4)."""
        tau = np.clip(np.atleast_1d(np.asarray(s, float)) / self.duration, 0.0, 1.0)
        q_u = self.coeffs.derivatives(rest_to_rest(tau), upto)
        out = [q_u[0]]
        if upto >= 1:
            du = rest_to_rest(tau, 1) / self.duration
            out.append(q_u[1] * du[:, None])
        if upto == 2:
            ddu = rest_to_rest(tau, 2) / self.duration**2
            out.append(q_u[2] * (du**2)[:, None] + q_u[1] * ddu[:, None])
        return out

    def cartesian(self, s, leg: Leg, q: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
        """Hip (n, 2) and feet {'left', 'right': (n, 2)} at phase-local times ``s`` (``q``: the joints there)."""
        q = self.joints(s) if q is None else q
        anchor = self.anchor
        a = _SIDE_JOINTS[anchor]
        _, foot_rel = leg.fk(q[:, a.start], q[:, a.start + 1])
        hip = self.feet_start[anchor] - foot_rel
        feet = {anchor: np.broadcast_to(self.feet_start[anchor], hip.shape).copy()}
        other = "left" if anchor == "right" else "right"
        o = _SIDE_JOINTS[other]
        feet[other] = hip + leg.fk(q[:, o.start], q[:, o.start + 1])[1]
        return hip, feet


class Samples:
    """Joint positions and velocities sampled every 1 / rate_hz from t = 0, queried by time.

    ``t`` (n,), ``q`` and ``qd`` (n, 4, JOINTS order; rad, rad/s). ``query(t)`` costs
    a few microseconds: an index and a linear blend of two samples.
    """

    def _init_samples(self, t: np.ndarray, q: np.ndarray, qd: np.ndarray, rate_hz: float) -> None:
        self.t, self.q, self.qd = t, q, qd
        self.rate_hz = rate_hz
        self._last = len(t) - 1
        self._q = self._qd = None  # what query() indexes: see _rows

    def _rows(self) -> tuple:
        """The samples as query() indexes them: Python lists, made once (indexing them beats numpy's 4x).

        Making them costs about 1 ms per 1500 samples: a subclass queried inside the
        control loop indexes its arrays instead (3 us a query, not 0.8).
        """
        return self.q.tolist(), self.qd.tolist()

    def query(self, t: float) -> tuple[list[float], list[float]]:
        """Joint positions (rad) and velocities (rad/s), in JOINTS order, at time t (clamped to the samples)."""
        if self._q is None:
            self._q, self._qd = self._rows()
        x = t * self.rate_hz
        if x <= 0.0:
            return self._q[0], [0.0, 0.0, 0.0, 0.0]
        i = int(x)
        if i >= self._last:
            return self._q[self._last], [0.0, 0.0, 0.0, 0.0]
        f = x - i
        a, b = self._q[i], self._q[i + 1]
        va, vb = self._qd[i], self._qd[i + 1]
        g = 1.0 - f
        return ([g * a[0] + f * b[0], g * a[1] + f * b[1], g * a[2] + f * b[2], g * a[3] + f * b[3]],
                [g * va[0] + f * vb[0], g * va[1] + f * vb[1], g * va[2] + f * vb[2], g * va[3] + f * vb[3]])


class GaitPlan(Samples):
    """A walk's joint samples (see :class:`Samples`), its phases, and the feet and hip they imply."""

    def __init__(self, t, q, qd, phases, params, spec):
        self._init_samples(t, q, qd, params.rate_hz)
        self.phases, self.params, self.spec = phases, params, spec
        self._cartesian = None  # hip and feet, made when first asked for: the control loop never does

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def _phase_samples(self):
        """(phase, sample indices, phase-local times) for every phase with samples."""
        starts = np.array([ph.t_start for ph in self.phases])
        which = np.clip(np.searchsorted(starts, self.t, side="right") - 1, 0, len(self.phases) - 1)
        for k, ph in enumerate(self.phases):
            sel = np.flatnonzero(which == k)
            if len(sel):
                yield ph, sel, np.clip(self.t[sel] - ph.t_start, 0.0, ph.duration)

    @property
    def hip(self) -> np.ndarray:
        """Hip positions (n, 2) in the gait frame (x forward, z up, origin at the starting stance foot; m)."""
        return self._hip_and_feet()[0]

    @property
    def feet(self) -> dict[str, np.ndarray]:
        """Feet positions {'left', 'right': (n, 2)} in the same frame as :attr:`hip`."""
        return self._hip_and_feet()[1]

    def _hip_and_feet(self):
        if self._cartesian is None:
            n = len(self.t)
            hip = np.empty((n, 2))
            feet = {"left": np.empty((n, 2)), "right": np.empty((n, 2))}
            for ph, sel, s in self._phase_samples():
                h, f = ph.cartesian(s, self.params.leg, self.q[sel])
                hip[sel] = h
                feet["left"][sel] = f["left"]
                feet["right"][sel] = f["right"]
            self._cartesian = hip, feet
        return self._cartesian

    @classmethod
    def from_phases(cls, phases: list[Phase], params, spec) -> GaitPlan:
        t0 = 0.0
        for ph in phases:
            ph.t_start = t0
            t0 += ph.duration
        n = int(math.floor(t0 * params.rate_hz + 1e-9)) + 1
        plan = cls(np.arange(n) / params.rate_hz, np.empty((n, 4)), np.empty((n, 4)), phases, params, spec)
        for ph, sel, s in plan._phase_samples():
            plan.q[sel], plan.qd[sel] = ph.motion(s, 1)
        plan.check_limits()
        return plan

    def check_limits(self) -> None:
        """Raise :class:`GaitError` if any sample leaves the joint limits or exceeds the speed limit."""
        p = self.params
        for j, name in enumerate(JOINTS):
            lo, hi = p.hip_limits_rad if name.endswith("hip") else p.knee_limits_rad
            col = self.q[:, j]
            if col.min() < lo - 1e-7 or col.max() > hi + 1e-7:
                bad = col.min() if col.min() < lo - 1e-7 else col.max()
                when = float(self.t[int(np.argmin(col) if col.min() < lo - 1e-7 else np.argmax(col))])
                raise GaitError(f"{name} reaches {np.degrees(bad):.1f} deg at t={when:.2f} s, outside "
                                f"[{np.degrees(lo):.0f}, {np.degrees(hi):.0f}] deg")
        fastest = float(np.max(np.abs(self.qd)))
        if fastest > p.max_joint_speed_rad_s * (1 + 1e-6):
            raise GaitError(f"a joint reaches {fastest:.2f} rad/s, over the {p.max_joint_speed_rad_s} rad/s limit")
        for ph in self.phases:
            peak = float(np.max(np.abs(ph.joints(np.linspace(0.0, ph.duration, 400), 2))))
            if peak > p.max_joint_accel_rad_s2 * 1.05:
                raise GaitError(f"{ph.name}: a joint accelerates at {peak:.0f} rad/s^2, over the "
                                f"{p.max_joint_accel_rad_s2} rad/s^2 limit")

    def stance_drift_m(self) -> float:
        """Largest movement of a foot that is down but not the anchor (while both feet are down)."""
        worst = 0.0
        for ph in self.phases:
            if ph.leg != "both":
                continue
            other = "left" if ph.anchor == "right" else "right"
            s = np.linspace(0, ph.duration, 100)
            _, feet = ph.cartesian(s, self.params.leg)
            worst = max(worst, float(np.max(np.hypot(*(feet[other] - ph.feet_start[other]).T))))
        return worst

    def to_dict(self) -> dict:
        """The plan as JSON-ready data (see the CLI's --json)."""
        p, spec = self.params, self.spec
        return {
            "rate_hz": p.rate_hz,
            "t": self.t.round(6).tolist(),
            "joints": {name: self.q[:, j].round(6).tolist() for j, name in enumerate(JOINTS)},
            "feet": {side: self.feet[side].round(6).tolist() for side in ("left", "right")},
            "hip": self.hip.round(6).tolist(),
            "phases": [{"name": ph.name, "leg": ph.leg, "t_start": round(ph.t_start, 6),
                        "t_end": round(ph.t_start + ph.duration, 6)} for ph in self.phases],
            "params": {"l1": p.leg.l1, "l2": p.leg.l2, "L": p.L, "foot_length_m": p.foot_length_m,
                       "toe_offset_m": p.toe_offset_m, "heel_offset_m": p.heel_offset_m,
                       "clearance_margin_m": p.clearance_margin_m,
                       "limits": {"hip": list(p.hip_limits_rad), "knee": list(p.knee_limits_rad)},
                       "max_joint_speed_rad_s": p.max_joint_speed_rad_s,
                       "max_joint_accel_rad_s2": p.max_joint_accel_rad_s2},
            "stairs": {"rise_m": list(spec.rises_m), "run_m": list(spec.runs_m),
                       "first_riser_x_m": spec.first_riser_x_m, "steps": len(spec.rises_m),
                       "direction": spec.direction},
        }


__all__ = ["GaitError", "GaitPlan", "JOINTS", "Phase", "Samples"]
