"""A gait plan: joint trajectories sampled at the control rate, cheap to query by time."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .kinematics import GaitError, Leg

JOINTS = ("left_hip", "left_knee", "right_hip", "right_knee")
_SIDE_JOINTS = {"left": slice(0, 2), "right": slice(2, 4)}


@njit(cache=True)
def _table_eval(q, d1, d2, h, u, out):
    """Motion.path on the table (q cubic Hermite, derivatives linear) for up to the second derivative."""
    last = len(q) - 2
    top = (len(q) - 1) * h
    upto = out.shape[0] - 1
    for n in range(len(u)):
        x = min(max(u[n], 0.0), top) / h
        i = min(int(x), last)
        f = x - i
        f2 = f * f
        f3 = f2 * f
        for k in range(q.shape[1]):
            out[0, n, k] = ((2 * f3 - 3 * f2 + 1) * q[i, k] + (f3 - 2 * f2 + f) * d1[i, k] * h
                            + (-2 * f3 + 3 * f2) * q[i + 1, k] + (f3 - f2) * d1[i + 1, k] * h)
            if upto >= 1:
                out[1, n, k] = d1[i, k] + f * (d1[i + 1, k] - d1[i, k])
            if upto >= 2:
                out[2, n, k] = d2[i, k] + f * (d2[i + 1, k] - d2[i, k])


class Motion:
    """Phases joined into one motion: q(u) along its path (``paths[k].at`` for u in [k, k + 1]), and a time law.

    q(u) is the two-link IK of the path's hip and feet, tabulated finely with its
    derivatives in u (differences of it) and interpolated in the table. ``law`` maps
    motion time to u; the motion is at rest at both ends (a foot has landed or the
    weight has settled there).
    """

    TABLE = 2000  # intervals of the table of q(u) and its derivatives, per unit of u

    def __init__(self, paths: list, leg: Leg, law=None):
        self.paths, self.leg, self.law = paths, leg, law
        self._table = None

    @property
    def length(self) -> int:
        return len(self.paths)

    @property
    def duration(self) -> float:
        return self.law.duration

    def q(self, u) -> np.ndarray:
        """Joint angles (n, 4) at path parameters ``u`` (clamped to [0, length]), from the IK."""
        u = np.clip(np.atleast_1d(np.asarray(u, float)), 0.0, self.length)
        k = np.minimum(u.astype(np.int64), self.length - 1)
        out = np.empty((len(u), 4))
        for i in np.unique(k):
            sel = k == i
            hip, feet = self.paths[i].at(u[sel] - i)
            straight = getattr(self.paths[i], "straight_leg", None)
            for side, cols in _SIDE_JOINTS.items():
                ik = self.leg.ik_straight if side == straight else self.leg.ik_many
                out[sel, cols] = ik(feet[side] - hip)
        return out

    def _tabulated(self):
        """q and its first three derivatives in u on a fine grid: differences of the IK, made once."""
        if self._table is None:
            n = self.TABLE * self.length
            h = self.length / n
            u = np.linspace(-2 * h, self.length + 2 * h, n + 5)    # the path is flat beyond its ends
            q = self.q(u)
            d1 = np.gradient(q, h, axis=0)
            d2 = np.gradient(d1, h, axis=0)
            d3 = np.gradient(d2, h, axis=0)
            self._table = (h, [a[2:-2] for a in (q, d1, d2, d3)])
        return self._table

    def rate_table(self) -> tuple[float, np.ndarray]:
        """The table's spacing in u and dq/du (N, 4) on it, from u = 0."""
        h, tab = self._tabulated()
        return h, tab[1]

    def path(self, u, upto: int = 2) -> list[np.ndarray]:
        """[q, dq/du, d2q/du2, d3q/du3][:upto + 1] at ``u`` (n,), each (n, 4), interpolated in the table
        (q by cubic Hermite, its derivatives linearly)."""
        h, tab = self._tabulated()
        if upto <= 2:
            u = np.ascontiguousarray(u, dtype=float).reshape(-1)
            out = np.empty((upto + 1, len(u), 4))
            _table_eval(tab[0], tab[1], tab[2], h, u, out)
            return list(out)
        x = np.clip(np.atleast_1d(np.asarray(u, float)), 0.0, self.length) / h
        i = np.minimum(x.astype(np.int64), len(tab[0]) - 2)
        f = (x - i)[:, None]
        q0, q1, d0, d1 = tab[0][i], tab[0][i + 1], tab[1][i] * h, tab[1][i + 1] * h
        f2, f3 = f * f, f * f * f
        out = [(2 * f3 - 3 * f2 + 1) * q0 + (f3 - 2 * f2 + f) * d0 + (-2 * f3 + 3 * f2) * q1 + (f3 - f2) * d1]
        for d in range(1, upto + 1):
            out.append(tab[d][i] + f * (tab[d][i + 1] - tab[d][i]))
        return out

    def motion(self, s, upto: int = 1) -> list[np.ndarray]:
        """[angles, rates, accelerations][:upto + 1] at motion times ``s``, each (len(s), 4)."""
        lw = self.law(np.atleast_1d(np.asarray(s, float)), upto)
        dq = self.path(lw[0], upto)
        out = [dq[0]]
        if upto >= 1:
            out.append(dq[1] * lw[1][:, None])
        if upto >= 2:
            out.append(dq[2] * (lw[1] ** 2)[:, None] + dq[1] * lw[2][:, None])
        return out

    def times_of(self, u_marks) -> np.ndarray:
        """The motion times at which u reaches each of ``u_marks`` (0 < u < length): interpolated on a
        coarse grid of the (monotone) law, then Newton steps."""
        target = np.asarray(u_marks, float)
        t = np.linspace(0.0, self.duration, 257)
        u = self.law(t, 0)[0]
        i = np.clip(np.searchsorted(u, target), 1, len(t) - 1)
        guess = t[i - 1] + (target - u[i - 1]) / np.maximum(u[i] - u[i - 1], 1e-15) * (t[i] - t[i - 1])
        for _ in range(4):
            uu, ud = self.law(guess, 1)
            step = np.where(ud > 1e-9, (uu - target) / np.maximum(ud, 1e-9), 0.0)
            guess = np.clip(guess - step, t[i - 1], t[i])
        return guess


@dataclass
class Phase:
    """One phase: the part [u_start, u_end] of motion ``owner``'s path (``path.at(u)``: hip and feet).

    ``leg`` swings ("both": both feet down); the hip is placed by the ``anchor`` leg,
    whose foot stays put. Times: ``t_start`` in the plan, ``duration``; within the
    motion it starts at ``t_in_motion``.
    """

    name: str
    leg: str
    anchor: str
    path: object
    feet_start: dict
    feet_end: dict
    label_start: str = ""
    label_end: str = ""
    step: int = 1
    owner: Motion | None = None
    index: int = 0
    u_start: float = 0.0
    u_end: float = 1.0
    t_in_motion: float = 0.0
    duration: float = 0.0
    t_start: float = 0.0

    @property
    def q_start(self) -> np.ndarray:
        return self.owner.q([self.u_start])[0]

    @property
    def q_end(self) -> np.ndarray:
        return self.owner.q([self.u_end])[0]

    def joints(self, s, derivative: int = 0) -> np.ndarray:
        """Joint angles (or rates, accelerations) at phase-local times ``s``, (len(s), 4)."""
        return self.motion(s, derivative)[derivative]

    def motion(self, s, upto: int = 1) -> list[np.ndarray]:
        """[angles, rates, accelerations][:upto + 1] at phase-local times ``s``, each (len(s), 4)."""
        s = np.clip(np.atleast_1d(np.asarray(s, float)), 0.0, self.duration)
        return self.owner.motion(self.t_in_motion + s, upto)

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


def motion_peaks(m: Motion, rate_hz: float = 4000.0):
    """Peak |acceleration| and |jerk| of motion ``m`` (the jerk as differences of accelerations every
    1 / rate_hz), and when (motion times)."""
    t = np.linspace(0.0, m.duration, max(8, int(math.ceil(m.duration * rate_hz)) + 1))
    acc = m.motion(t, 2)[2]
    jerk = np.abs(np.diff(acc, axis=0)) / (t[1] - t[0])
    ia, ij = np.unravel_index(np.argmax(np.abs(acc)), acc.shape), np.unravel_index(np.argmax(jerk), jerk.shape)
    return float(np.abs(acc[ia])), float(jerk[ij]), (float(t[ia[0]]), float(t[ij[0]]))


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

    @property
    def motions(self) -> list[Motion]:
        out: list[Motion] = []
        for ph in self.phases:
            if not out or ph.owner is not out[-1]:
                out.append(ph.owner)
        return out

    @property
    def step_durations_s(self) -> list[float]:
        """Each step's duration (s), both legs, from standing to standing."""
        steps: dict[int, float] = {}
        for ph in self.phases:
            steps[ph.step] = steps.get(ph.step, 0.0) + ph.duration
        return [steps[k] for k in sorted(steps)]

    @classmethod
    def from_phases(cls, phases: list[Phase], params, spec) -> GaitPlan:
        """The plan of ``phases``, timed by their motions' laws (consecutive phases of a motion in order)."""
        t0, owner, motion_t0 = 0.0, None, 0.0
        for ph in phases:
            if ph.owner is not owner:
                if owner is not None:
                    t0 = motion_t0 + owner.duration
                owner, motion_t0 = ph.owner, t0
                cuts = sorted({p.u_start for p in phases if p.owner is owner} - {0.0})
                at = dict(zip(cuts, owner.times_of(cuts))) if cuts else {}
                at[0.0], at[float(owner.length)] = 0.0, owner.duration
            a, b = at[ph.u_start], at[ph.u_end]
            ph.t_in_motion, ph.duration, ph.t_start = float(a), float(b - a), motion_t0 + float(a)
        t0 = motion_t0 + owner.duration
        n = int(math.floor(t0 * params.rate_hz + 1e-9)) + 1
        plan = cls(np.arange(n) / params.rate_hz, np.empty((n, 4)), np.empty((n, 4)), phases, params, spec)
        for ph, sel, s in plan._phase_samples():
            plan.q[sel], plan.qd[sel] = ph.motion(s, 1)
        plan.check_limits()
        return plan

    def check_limits(self) -> None:
        """Raise :class:`GaitError` if the samples leave the joint limits or exceed the speed, acceleration
        or jerk limit at the plan's speed setting (the last two from differences of the sampled rates)."""
        p = self.params
        for j, name in enumerate(JOINTS):
            lo, hi = p.hip_limits_rad if name.endswith("hip") else p.knee_limits_rad
            col = self.q[:, j]
            if col.min() < lo - 1e-7 or col.max() > hi + 1e-7:
                bad = col.min() if col.min() < lo - 1e-7 else col.max()
                when = float(self.t[int(np.argmin(col) if col.min() < lo - 1e-7 else np.argmax(col))])
                raise GaitError(f"{name} reaches {np.degrees(bad):.1f} deg at t={when:.2f} s, outside "
                                f"[{np.degrees(lo):.0f}, {np.degrees(hi):.0f}] deg")
        v, a, jerk = p.limits
        tol = 1 + 1e-9
        fastest = float(np.max(np.abs(self.qd)))
        if fastest > v * tol:
            raise GaitError(f"a joint reaches {fastest:.3f} rad/s, over the {v:g} rad/s limit")
        # Differences of the sampled rates: each is the acceleration (or jerk) somewhere between the samples.
        dt = 1.0 / self.rate_hz
        # And the angles move no further between samples than the speed allows: no jump where motions join.
        steps = np.abs(np.diff(self.q, axis=0))
        if len(steps) and steps.max() > v * dt * (1 + 1e-6):
            k = int(np.argmax(steps.max(axis=1)))
            raise GaitError(f"a joint jumps {np.degrees(steps[k].max()):.2f} deg at t={self.t[k]:.2f} s, more than "
                            f"its speed limit allows in a sample")
        acc = np.diff(self.qd, axis=0) / dt
        if len(acc) and np.abs(acc).max() > a * tol:
            k = int(np.argmax(np.abs(acc).max(axis=1)))
            raise GaitError(f"a joint accelerates at {np.abs(acc[k]).max():.2f} rad/s^2 at t={self.t[k]:.2f} s, "
                            f"over the {a:g} rad/s^2 limit")
        jerks = np.abs(np.diff(acc, axis=0)) / dt
        if len(jerks) and jerks.max() > jerk * tol:
            k = int(np.argmax(jerks.max(axis=1)))
            raise GaitError(f"a joint's jerk reaches {jerks[k].max():.0f} rad/s^3 at t={self.t[k]:.2f} s, over "
                            f"the {jerk:g} rad/s^3 limit")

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
            "phases": [{"name": ph.name, "leg": ph.leg, "step": ph.step, "t_start": round(ph.t_start, 6),
                        "t_end": round(ph.t_start + ph.duration, 6)} for ph in self.phases],
            "step_durations_s": [round(d, 4) for d in self.step_durations_s],
            "params": {"l1": p.leg.l1, "l2": p.leg.l2, "L": p.L, "foot_length_m": p.foot_length_m,
                       "toe_offset_m": p.toe_offset_m, "heel_offset_m": p.heel_offset_m,
                       "clearance_margin_m": p.clearance_margin_m,
                       "limits": {"hip": list(p.hip_limits_rad), "knee": list(p.knee_limits_rad)},
                       "max_joint_speed_rad_s": p.max_joint_speed_rad_s,
                       "max_joint_accel_rad_s2": p.max_joint_accel_rad_s2,
                       "max_joint_jerk_rad_s3": p.max_joint_jerk_rad_s3, "speed": p.speed},
            "stairs": {"rise_m": list(spec.rises_m), "run_m": list(spec.runs_m),
                       "first_riser_x_m": spec.first_riser_x_m, "steps": len(spec.rises_m),
                       "direction": spec.direction},
        }


__all__ = ["GaitError", "GaitPlan", "JOINTS", "Motion", "Phase", "Samples", "motion_peaks"]
