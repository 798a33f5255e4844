"""Gait benchmark: how long a step takes, how long it takes to plan, and what a setpoint costs the loop.

Step durations: a grid of code-compliant staircases (rise 100-200 mm, run 240-350 mm,
three steps, both directions) planned now and by the planner as it was before the
time-optimal re-timing (``--baseline-rev``, loaded from git into a package of its own
and run in this process), with a lower bound from the limits alone (each motion's
slowest joint moving its net distance with a jerk-limited profile, or its total
travel at the speed limit), and ``ruckig``'s jerk-limited time-optimal motion between each
motion's end postures as a check on that bound's net part (it follows no path). Planning:
one step as the service plans it (``planner_worker.plan_step``), warm, the median of ``--reps``, against the baseline
planning the same step the same way; and the TOPP-RA stage alone against the
``toppra`` package on the same grids, when it is installed. Query: ``StepPlan.query``
on a plan in shared memory, as the control loop reads it, against evaluating the
motion (path and time law) at the query time.
"""

from __future__ import annotations

import argparse
import importlib
import json
import queue
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from exo_service.gait.planner import GaitParams, lower_bound_s, plan_stairs
from exo_service.gait.stairs import StairSpec
from exo_service.gait.timing import topp_grid
from exo_service.service.config import load_config
from exo_service.service.planner_worker import _publish_plan, _unlink_untaken, gait_params, plan_step
from exo_service.service.stepplan import StepPlan

REPO = Path(__file__).resolve().parents[1]
RISES_MM = (100, 125, 150, 175, 200)
RUNS_MM = (240, 270, 300, 350)
BEFORE_TOPP = "22b57e8"   # the planner with its fixed phase times (12 s a step)


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=REPO, check=True, capture_output=True, text=True).stdout.strip()


def load_baseline(rev: str):
    """The gait package as it was at ``rev``, importable as ``gait_before``."""
    tmp = Path(tempfile.mkdtemp(prefix="gait-before-"))
    pkg = tmp / "gait_before"
    pkg.mkdir()
    for name in _git("ls-tree", "--name-only", rev, "exo_service/gait/").split():
        if name.endswith(".py"):
            (pkg / Path(name).name).write_text(_git("show", f"{rev}:{name}"))
    sys.path.insert(0, str(tmp))
    return importlib.import_module("gait_before.planner"), importlib.import_module("gait_before.stairs")


def _median_ms(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def _motions_of_step(plan, step: int):
    seen = []
    for ph in plan.phases:
        if ph.step == step and ph.owner not in seen:
            seen.append(ph.owner)
    return seen


def _ruckig_s(m, params) -> float | None:
    """The jerk-limited time-optimal rest-to-rest motion between ``m``'s end postures by ``ruckig``, all
    joints together: it follows no path (a straight line in joint space would not clear the nosing),
    so it is a check on the lower bound's net part, not a planner."""
    try:
        from ruckig import InputParameter, Result, Ruckig, Trajectory
    except ImportError:
        return None
    v, a, j = params.limits
    q = m.path(np.array([0.0, float(m.length)]), 0)[0]
    inp = InputParameter(4)
    inp.current_position, inp.target_position = q[0].tolist(), q[1].tolist()
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v] * 4, [a] * 4, [j] * 4
    traj = Trajectory(4)
    if Ruckig(4).calculate(inp, traj) not in (Result.Working, Result.Finished):
        return None
    return float(traj.duration)


def grid(before) -> list[dict]:
    rows = []
    for direction in ("ascending", "descending"):
        for rise in RISES_MM:
            for run in RUNS_MM:
                spec = StairSpec.uniform(rise / 1e3, run / 1e3, 3, 0.22, direction)
                plan = plan_stairs(spec)
                v = plan.params.limits[0]
                bounds, peaks, ruck = [], [], []
                for step in (1, 2, 3):
                    motions = _motions_of_step(plan, step)
                    bounds.append(sum(lower_bound_s(m, plan.params) for m in motions))
                    r = [_ruckig_s(m, plan.params) for m in motions]
                    ruck.append(None if None in r else sum(r))
                    longest = max(motions, key=lambda m: m.duration)
                    t = np.linspace(0.0, longest.duration, 2000)
                    peaks.append(float(np.abs(longest.motion(t, 1)[1]).max()) / v)
                row = {"direction": direction, "rise_mm": rise, "run_mm": run,
                       "step_s": [round(d, 3) for d in plan.step_durations_s], "lower_bound_s": bounds,
                       "peak_speed_share_longest_motion": peaks, "ruckig_rest_to_rest_s": ruck}
                if before is not None:
                    planner_b, stairs_b = before
                    try:
                        old = planner_b.plan_stairs(stairs_b.StairSpec.uniform(rise / 1e3, run / 1e3, 3, 0.22,
                                                                               direction))
                        steps_old: dict[int, float] = {}
                        for ph in old.phases:
                            k = int(ph.name.split("-")[0][4:])
                            steps_old[k] = steps_old.get(k, 0.0) + ph.duration
                        row["before_step_s"] = [round(steps_old[k], 3) for k in sorted(steps_old)]
                    except ValueError as exc:
                        row["before_refused"] = str(exc)
                rows.append(row)
    return rows


def planning(before, reps: int) -> dict:
    cfg = load_config(REPO / "config" / "mock.toml")
    params = gait_params(cfg)
    measured = {"riser_height_mm": 150.0, "tread_depth_mm": 280.0, "steps": [], "distance_to_first_step_mm": 350.0,
                "direction": "ascending"}
    out = {}
    for direction in ("ascending", "descending"):
        latest = dict(measured, direction=direction)
        out[direction] = {"step1_ms": _median_ms(lambda m=latest: plan_step(1, 3, m, params), reps),
                          "step2_ms": _median_ms(lambda m=latest: plan_step(2, 3, m, params, m), reps)}
        if before is not None:
            planner_b, stairs_b = before
            spec = stairs_b.StairSpec((0.15,), (0.28,), 0.35, direction)
            old_params = planner_b.GaitParams(phase_time_s=cfg["gait"].get("phase_time_s", 0.5))
            out[direction]["before_step1_ms"] = _median_ms(
                lambda s=spec, o=old_params, b=planner_b: b.plan_stairs(s, o), reps)
    return out


def topp_versus_toppra(reps: int) -> dict | None:
    """The TOPP-RA stage on each motion's grid (speed and acceleration limits): ours against the package's,
    both on the motion's own path and derivatives, the constraints at the grid points (collocation)."""
    try:
        import toppra
        import toppra.algorithm
        import toppra.constraint
        from toppra.interpolator import AbstractGeometricPath
    except ImportError:
        return None

    class MotionPath(AbstractGeometricPath):
        def __init__(self, m):
            self.m = m

        def __call__(self, ss, order=0):
            out = self.m.path(np.atleast_1d(np.asarray(ss, float)), order)[order]
            return out if np.ndim(ss) else out[0]

        @property
        def dof(self):
            return 4

        @property
        def path_interval(self):
            return np.array([0.0, float(self.m.length)])

    toppra.setup_logging("ERROR")
    plan = plan_stairs(StairSpec.uniform(0.15, 0.28, 1, 0.22))
    v, a, _ = plan.params.limits
    ours, theirs, t_ours, t_theirs = [], [], [], []
    for m in plan.motions:
        u = np.linspace(0.0, 1.0, 161)
        q, dq, ddq = m.path(u, 2)
        with np.errstate(divide="ignore"):
            xmax = np.minimum((v / np.abs(dq)) ** 2, 1e6).min(axis=1)
        ours.append(_median_ms(lambda d1=dq, d2=ddq, b=xmax, du=float(u[1] - u[0]): topp_grid(d1, d2, b, du, a),
                               reps))
        x = topp_grid(dq, ddq, xmax, float(u[1] - u[0]), a)
        rate = np.sqrt(np.maximum(x, 0.0))
        t_ours.append(float(np.sum(2 * np.diff(u) / np.maximum(rate[:-1] + rate[1:], 1e-12))))
        collocation = toppra.constraint.DiscretizationType.Collocation
        cons = [toppra.constraint.JointVelocityConstraint(np.tile([-v, v], (4, 1))),
                toppra.constraint.JointAccelerationConstraint(np.tile([-a, a], (4, 1)),
                                                              discretization_scheme=collocation)]

        def solve(cons=cons, path=MotionPath(m), u=u):
            algo = toppra.algorithm.TOPPRA(cons, path, gridpoints=u, parametrizer="ParametrizeConstAccel")
            return algo.compute_parameterization(0, 0)

        theirs.append(_median_ms(solve, reps))
        sd = solve()[1]   # path velocities du/dt (not their squares)
        if sd is None:
            t_theirs.append(float("nan"))
            continue
        t_theirs.append(float(np.sum(2 * np.diff(u) / np.maximum(sd[:-1] + sd[1:], 1e-12))))
    return {"ours_ms": ours, "toppra_ms": theirs, "ours_duration_s": t_ours, "toppra_duration_s": t_theirs}


def query(reps: int, n: int, seed: int) -> dict:
    plan = plan_stairs(StairSpec.uniform(0.15, 0.28, 1, 0.22))
    results, segments = queue.Queue(), []
    _publish_plan(plan, 1, 1, results, segments)
    step = StepPlan(results.get_nowait())
    times = np.random.default_rng(seed).uniform(0, plan.duration, n).tolist()
    starts = [ph.t_start - ph.t_in_motion for ph in plan.phases]

    def direct(t):
        k = int(np.searchsorted(starts, t, side="right")) - 1
        return plan.phases[k].owner.motion([t - starts[k]], 1)

    def per_call_us(fn, ts):
        best = np.inf
        for _ in range(reps):
            t0 = time.perf_counter()
            for t in ts:
                fn(t)
            best = min(best, (time.perf_counter() - t0) / len(ts))
        return best * 1e6

    out = {"stepplan_query_us": per_call_us(step.query, times), "direct_eval_us": per_call_us(direct, times[: n // 20])}
    step.close()
    _unlink_untaken(segments)
    return out


def _fmt(values) -> str:
    return "-" if None in values else f"{max(values):.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=15, help="repetitions of each timing (median, warm)")
    ap.add_argument("--queries", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0, help="seed of the query times")
    ap.add_argument("--baseline-rev", default=BEFORE_TOPP,
                    help="git revision of the planner before (default: the last before the time-optimal timing)")
    ap.add_argument("--out", default="out/bench_gait.json")
    args = ap.parse_args(argv)
    before, rev = None, args.baseline_rev
    try:
        before = load_baseline(rev)
    except (subprocess.CalledProcessError, FileNotFoundError, ImportError) as exc:
        print(f"(no baseline: {exc})", file=sys.stderr)
    t0 = time.perf_counter()
    plan_stairs(StairSpec.uniform(0.15, 0.28, 1, 0.22))  # the first plan of a process compiles its kernels
    first_ms = (time.perf_counter() - t0) * 1e3
    rows = grid(before)
    plans = planning(before, args.reps)
    topp = topp_versus_toppra(args.reps)
    q = query(5, args.queries, args.seed)
    speeds = {f: plan_stairs(StairSpec.uniform(0.15, 0.28, 1, 0.22), GaitParams(speed=f)).step_durations_s[0]
              for f in (1.0, 0.5, 0.25, 0.1)}
    report = {"baseline_rev": rev, "first_plan_ms": first_ms, "grid": rows, "planning": plans, "topp": topp,
              "query": q, "speed_step_s": speeds}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    out: list[str] = []

    out.append(f"## Gait: step durations, 3 steps each, both legs (s; before = {rev and rev[:8]})\n")
    out.append("| direction | rise mm | run mm | before | after (max of 3) | lower bound | "
               "ruckig, end to end | peak speed, longest motion |")
    out.append("|---|---|---|---|---|---|---|---|")
    for r in rows:
        old = (f"{max(r['before_step_s']):.1f}" if "before_step_s" in r else
               "refused" if "before_refused" in r else "-")
        out.append(f"| {r['direction']} | {r['rise_mm']} | {r['run_mm']} | {old} | {max(r['step_s']):.2f} | "
              f"{max(r['lower_bound_s']):.2f} | {_fmt(r['ruckig_rest_to_rest_s'])} | "
              f"{min(r['peak_speed_share_longest_motion']):.0%} |")
    for d in ("ascending", "descending"):
        after = [max(r["step_s"]) for r in rows if r["direction"] == d]
        old = [max(r["before_step_s"]) for r in rows if r["direction"] == d and "before_step_s" in r]
        refused = sum("before_refused" in r for r in rows if r["direction"] == d)
        out.append(f"\n{d}: after {min(after):.2f}-{max(after):.2f} s a step"
              + (f", before {min(old):.1f}-{max(old):.1f} s ({refused} of {len(after)} refused)" if old else ""))
    out.append(f"\n## Gait: planning one step as the service does (ms, warm median of {args.reps})\n")
    out.append("| direction | step 1 | step 2 | before, step 1 |")
    out.append("|---|---|---|---|")
    for d, r in plans.items():
        before = r.get("before_step1_ms", float("nan"))
        out.append(f"| {d} | {r['step1_ms']:.1f} | {r['step2_ms']:.1f} | {before:.1f} |")
    out.append(f"\nfirst plan of a process (compiling the kernels): {first_ms:.0f} ms")
    if topp:
        out.append("\n## TOPP-RA stage per motion: ours (numba) against the toppra package, same grid (161 points)\n")
        out.append("| motion | ours ms | toppra ms | ours s | toppra s |")
        out.append("|---|---|---|---|---|")
        for k in range(len(topp["ours_ms"])):
            out.append(f"| {k + 1} | {topp['ours_ms'][k]:.3f} | {topp['toppra_ms'][k]:.2f} | "
                  f"{topp['ours_duration_s'][k]:.3f} | {topp['toppra_duration_s'][k]:.3f} |")
    out.append(f"\nquery: StepPlan.query {q['stepplan_query_us']:.2f} us, evaluating the motion "
          f"{q['direct_eval_us']:.0f} us "
          f"({q['direct_eval_us'] / q['stepplan_query_us']:.0f}x)")
    out.append("speed setting, one step 150 x 280 mm up: " + ", ".join(f"{f:g}: {s:.2f} s" for f, s in speeds.items()))
    text = "\n".join(out)
    print(text)
    from docs_section import write_section  # beside this script

    write_section("gait", text)  # its section of docs/benchmarks.md
    return 0


if __name__ == "__main__":
    sys.exit(main())
