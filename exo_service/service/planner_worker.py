"""Gait planning in its own process: each step planned on request and published in shared memory.

Planning a step (its three motions re-timed to the joint limits) takes about 7 ms
alone; in the demo's service runs 12-63 ms, sharing CPU 0 with perception and the
mocks on a loaded machine (about 2.5x the quintic planner it replaced, measured
alternately); at SCHED_FIFO 1 (``service.realtime``) nothing of the service's own
takes that CPU from it.
Done in the perception process it delayed the frames behind it, and with
perception sharing the loop's CPU it ran at the share the loop leaves; here it
runs where ``service.planner_cpu`` puts it.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time

import numpy as np

from drivers.mockrig import MOCKS_NICE
from drivers.spawn import settle

from .rtloop import freeze_heap, make_realtime


def _publish_plan(plan, step: int, count: int, results: mp.Queue, segments: list, times: dict | None = None) -> None:
    """The plan's samples into a new shared-memory segment, which the loop copies and unlinks (stepplan).

    This process keeps no mapping of it (closed once written, no view left), only
    its name in ``segments``, to unlink at the end what the loop never took.
    """
    from multiprocessing import shared_memory

    n = len(plan.t)
    shm = shared_memory.SharedMemory(create=True, size=max(1, n * 9 * 8))
    block = np.ndarray((n, 9), dtype=np.float64, buffer=shm.buf)
    block[:, 0] = plan.t
    block[:, 1:5] = plan.q
    block[:, 5:9] = plan.qd
    del block  # no view may outlive the mapping (see stepplan.take_segment)
    segments.append(shm.name)
    shm.close()
    results.put({"kind": "plan", "step": step, "count": count, "shm": shm.name, "n": n, "rate_hz": plan.rate_hz,
                 "duration": plan.duration, "t_done": time.monotonic(), **(times or {}),
                 "rise_mm": plan.spec.rises_m[0] * 1e3,
                 "run_mm": None if plan.spec.runs_m[0] is None else plan.spec.runs_m[0] * 1e3,
                 "phases": [(ph.name, ph.leg, ph.t_start, ph.t_start + ph.duration) for ph in plan.phases]})


def gait_params(cfg: dict):
    """The planner's parameters from the gait and safety sections (the tighter speed limit wins)."""
    from exo_service.gait.planner import GaitParams

    g, sf = cfg["gait"], cfg["safety"]
    return GaitParams(max_joint_speed_rad_s=min(g["max_joint_speed_rad_s"], sf["max_joint_speed_rad_s"]),
                      max_joint_accel_rad_s2=g["max_joint_accel_rad_s2"],
                      max_joint_jerk_rad_s3=g["max_joint_jerk_rad_s3"], speed=g["speed"],
                      clearance_margin_m=g["clearance_mm"] / 1000.0,
                      rate_hz=cfg["service"]["rate_hz"],
                      hip_limits_rad=tuple(np.deg2rad(sf["hip_limits_deg"])),
                      knee_limits_rad=tuple(np.deg2rad(sf["knee_limits_deg"])))


def plan_step(step: int, count: int, latest: dict, params, origin: dict | None = None):
    """The plan of ``step`` (1-based) of ``count``: from standing to standing on its tread.

    Step 1 starts at the measured distance to the first edge, with that step's own
    rise when measured. A later step starts where the previous one left the feet
    (its landing point on the tread), and takes the run of ``latest``, the newest
    confirmed measurement, and its own rise as ``origin`` (the measurement step 1 was
    planned from, seen from where the climb began) has it, else ``latest``'s: the
    camera has moved on since, so which riser ``latest``'s first entry is would be
    a guess, but the staircase's medians are not, and ``origin``'s steps are indexed
    from the first. Runs are medians always: a far tread, partly seen, measured up
    to 9 mm short where the rises were within 1.5 mm. A climb of more than one step
    needs the run: unmeasured, the step is refused.
    Steps end with the feet together and the legs straight, so consecutive plans join.
    """
    from exo_service.gait.kinematics import GaitError
    from exo_service.gait.planner import landing_offset_m, plan_stairs
    from exo_service.gait.stairs import StairSpec

    rise = latest["riser_height_mm"] / 1000.0
    if latest["tread_depth_mm"] is None and count > 1:
        # Where the next riser stands decides where the foot may land: never a guess.
        raise GaitError(f"the tread depth was not measured, and the climb has {count} steps")
    run = (latest["tread_depth_mm"] or 0.0) / 1000.0
    own = _own_rise_mm(latest if step == 1 else origin, step)
    rise = own / 1000.0 if own is not None else rise
    if step == 1:
        edge = latest["distance_to_first_step_mm"] / 1000.0
    else:
        edge = run - landing_offset_m(params)
    last = step == count
    return plan_stairs(StairSpec((rise,), (None if last else run,), edge, latest["direction"]), params)


def _own_rise_mm(measured: dict | None, step: int) -> float | None:
    """Step ``step``'s own rise in ``measured`` (its steps nearest first, from the first), if measured."""
    steps = measured["steps"] if measured is not None else []
    return steps[step - 1].get("rise_mm") if step <= len(steps) else None


def _warm_up(params) -> None:
    """Plan one step and throw it away: the first plan of a process pays for imports and first calls
    (about 0.4 s), which must not fall on the frame that confirms a staircase."""
    plan_step(1, 1, {"riser_height_mm": 150.0, "tread_depth_mm": 280.0, "steps": [],
                     "distance_to_first_step_mm": 350.0, "direction": "ascending"}, params)


def _planner(cfg: dict, requests, results: mp.Queue, stop) -> None:
    from exo_service.gait.kinematics import GaitError

    s = cfg["service"]
    # Not niced like perception: a plan is a few milliseconds now and then, and the first one is on the way
    # from the confirming frame to the climb. Niced alike, sharing CPU 0 with perception, it took 18-33 ms.
    settle(s["planner_cpu"], 0, "exo-planner")
    params = gait_params(cfg)
    _warm_up(params)
    freeze_heap()
    if s["realtime"]:
        # Step 1's plan is on the way from the confirming frame to the climb. At SCHED_OTHER it took the share
        # of its CPU the mock devices left it (9-28 ms in the bench's service runs, 6 ms alone). Priority 1,
        # the lowest, is above every SCHED_OTHER process and below each of the service's own threads.
        make_realtime(1, s["planner_cpu"], who="planner")
    elif s["loop_cpu"] >= 0 and 0 <= s["planner_cpu"] != s["loop_cpu"]:
        # Where the process may raise its priority (root, CAP_SYS_NICE): above perception, level with the mock
        # devices; at nice 0 against perception's 5 it had three quarters of its CPU while perception ran. Only
        # when pinned apart from the loop, which runs at nice 0 here and must not be outranked; and after the
        # warm-up, which would take the CPU from the mocks at start-up.
        try:
            os.setpriority(os.PRIO_PROCESS, 0, MOCKS_NICE)
        except (PermissionError, AttributeError):
            pass  # unprivileged: at nice 0, as before
    segments: list = []
    refused = False
    while not stop.is_set():
        if not requests.poll(0.05):
            continue
        req = requests.recv()
        if refused:
            continue  # after a refused step nothing further is planned: the loop holds on the fault
        t_started = time.monotonic()
        try:
            plan = plan_step(req["step"], req["count"], req["latest"], params, req.get("origin"))
            _publish_plan(plan, req["step"], req["count"], results, segments,
                          {"t_requested": req["t_requested"], "t_started": t_started})
        except GaitError as exc:
            refused = True
            results.put({"kind": "fault", "message": f"gait: step {req['step']} refused: {exc}"})
    stop.wait()
    _unlink_untaken(segments)


def _unlink_untaken(names: list[str]) -> None:
    """Unlink the segments published that the loop never took (it unlinks those it takes)."""
    from multiprocessing import shared_memory

    for name in names:
        try:
            shm = shared_memory.SharedMemory(name=name)
        except FileNotFoundError:
            continue
        shm.close()
        try:
            shm.unlink()
        except FileNotFoundError:
            pass
