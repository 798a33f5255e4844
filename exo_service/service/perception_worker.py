"""Perception in its own process: it owns the camera, measures every frame, fuses, and reports.

The loop never waits on it: it reads results from a queue without blocking and
writes the IMU pitch into a shared value the worker reads for each frame.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import time

import numpy as np

from drivers.spawn import start_process


def fuse(history: list[dict], frames: int, tolerance_mm: float) -> dict | None:
    """The staircase once the last ``frames`` detections agree within ``tolerance_mm``, else None."""
    recent = history[-frames:]
    if len(recent) < frames or not all(h["detected"] for h in recent):
        return None
    if len({h["direction"] for h in recent}) != 1:
        return None
    rises = np.array([h["riser_height_mm"] for h in recent], dtype=float)
    runs = np.array([h["tread_depth_mm"] if h["tread_depth_mm"] is not None else np.nan for h in recent])
    if np.ptp(rises) > tolerance_mm or (np.all(np.isfinite(runs)) and np.ptp(runs) > tolerance_mm):
        return None
    out = dict(recent[-1])
    out["riser_height_mm"] = float(np.median(rises))
    out["tread_depth_mm"] = float(np.nanmedian(runs)) if np.any(np.isfinite(runs)) else None
    return out


def _publish_plan(plan, step: int, count: int, results: mp.Queue, segments: list) -> None:
    """The plan's samples into shared memory; the loop maps them without copying or unpickling."""
    from multiprocessing import shared_memory

    n = len(plan.t)
    shm = shared_memory.SharedMemory(create=True, size=max(1, n * 9 * 8))
    block = np.ndarray((n, 9), dtype=np.float64, buffer=shm.buf)
    block[:, 0] = plan.t
    block[:, 1:5] = plan.q
    block[:, 5:9] = plan.qd
    segments.append(shm)
    results.put({"kind": "plan", "step": step, "count": count, "shm": shm.name, "n": n, "rate_hz": plan.rate_hz,
                 "duration": plan.duration, "t_done": time.monotonic(),
                 "phases": [(ph.name, ph.leg, ph.t_start, ph.t_start + ph.duration) for ph in plan.phases]})


def gait_params(cfg: dict):
    """The planner's parameters from the gait and safety sections (the tighter speed limit wins)."""
    from exo_service.gait.planner import GaitParams

    g, sf = cfg["gait"], cfg["safety"]
    return GaitParams(max_joint_speed_rad_s=min(g["max_joint_speed_rad_s"], sf["max_joint_speed_rad_s"]),
                      max_joint_accel_rad_s2=g["max_joint_accel_rad_s2"],
                      clearance_margin_m=g["clearance_mm"] / 1000.0, phase_time_s=g["phase_time_s"],
                      rate_hz=cfg["service"]["rate_hz"],
                      hip_limits_rad=tuple(np.deg2rad(sf["hip_limits_deg"])),
                      knee_limits_rad=tuple(np.deg2rad(sf["knee_limits_deg"])))


def step_count(confirmed: dict, cfg: dict) -> int:
    """Steps to climb: those measured at confirmation (the mock scene's own count on the mock camera,
    whose far steps can fall outside the corridor measured)."""
    return cfg["scene"]["steps"] if cfg["camera"]["driver"] == "mock" else max(1, len(confirmed["steps"]))


def plan_step(step: int, count: int, latest: dict, params):
    """The plan of ``step`` (1-based) of ``count``: from standing to standing on its tread.

    Step 1 starts at the measured distance to the first edge, with that step's own
    rise when measured. A later step starts where the previous one left the feet
    (its landing point on the tread), and takes the rise and run of ``latest``, the
    newest confirmed measurement: the camera has moved on by then, so which riser
    its first entry is would be a guess, but the staircase's medians are not.
    Steps end with the feet together and the legs straight, so consecutive plans join.
    """
    from exo_service.gait.planner import landing_offset_m, plan_stairs
    from exo_service.gait.stairs import StairSpec

    rise = latest["riser_height_mm"] / 1000.0
    run = (latest["tread_depth_mm"] or 280.0) / 1000.0
    if step == 1:
        first = latest["steps"][0] if latest["steps"] else {}
        rise = (first.get("rise_mm") or rise * 1000.0) / 1000.0
        edge = latest["distance_to_first_step_mm"] / 1000.0
    else:
        edge = run - landing_offset_m(params)
    last = step == count
    return plan_stairs(StairSpec((rise,), (None if last else run,), edge, latest["direction"]), params)


def _plan_and_publish(step: int, count: int, latest: dict, params, results: mp.Queue, segments: list) -> bool:
    from exo_service.gait.kinematics import GaitError

    try:
        _publish_plan(plan_step(step, count, latest, params), step, count, results, segments)
        return True
    except GaitError as exc:
        results.put({"kind": "fault", "message": f"gait: step {step} refused: {exc}"})
        return False


def _warm_up_planner(params) -> None:
    """Plan one step and throw it away: the first plan of a process pays for imports and first calls
    (about 0.4 s), which must not fall on the frame that confirms a staircase."""
    plan_step(1, 1, {"riser_height_mm": 150.0, "tread_depth_mm": 280.0, "steps": [],
                     "distance_to_first_step_mm": 350.0, "direction": "ascending"}, params)


def _worker(cfg: dict, pitch, want_step, results: mp.Queue, stop) -> None:
    # Measuring is best effort; the loop's helpers and the devices (mocks included) come first.
    os.nice(cfg["service"]["perception_nice"])
    cpu = cfg["service"]["perception_cpu"]
    if cpu >= 0:
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError:
            pass
    from drivers.factory import make_camera
    from exo_service.perception.pipeline import measure_cloud, measure_depth
    from exo_service.perception.report import measurement_dict
    from exo_service.service.scene import mock_scene_and_walk

    params = gait_params(cfg)
    _warm_up_planner(params)
    scene, walk = mock_scene_and_walk(cfg)
    cam = make_camera(cfg["camera"], scene, walk, cfg["source"])
    try:
        cam.configure()
        cam.activate()
    except Exception as exc:  # noqa: BLE001 - reported to the loop as a fault
        results.put({"kind": "fault", "message": f"camera: {exc}"})
        return
    history: list[dict] = []
    segments: list = []
    latest = None  # the newest confirmed staircase
    count = planned = 0
    while not stop.is_set():
        if latest is not None and planned == 0:
            count = step_count(latest, cfg)
        # Step 1 as soon as the stairs are confirmed, here rather than on a thread sharing the interpreter
        # with the next frame; step k + 1 once the loop has started step k, from the newest measurement.
        if latest is not None and planned < min(max(want_step.value, 1), count):
            planned += 1
            if not _plan_and_publish(planned, count, latest, params, results, segments):
                count = planned - 1
        status, frame = cam.read()
        if not status.ok:
            results.put({"kind": "fault", "message": status.message})
            time.sleep(0.05)
            continue
        if frame is None:
            time.sleep(0.002)
            continue
        p = pitch.value
        t0 = time.monotonic()
        try:
            if frame.points_m is not None:
                m = measure_cloud(frame.points_m, pitch_rad=p if np.isfinite(p) else None)
            else:
                m = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=p if np.isfinite(p) else None)
            row = measurement_dict(f"frame{frame.seq}", m)
        except ValueError as exc:
            row = {"detected": False, "error": str(exc)}
        row.update({"kind": "measurement", "seq": frame.seq, "t_frame": frame.t, "t_done": time.monotonic(),
                    "compute_ms": (time.monotonic() - t0) * 1e3})
        history.append(row)
        history = history[-20:]
        row["confirmed"] = fuse(history, cfg["service"]["confirm_frames"], cfg["service"]["confirm_tolerance_mm"])
        if row["confirmed"] and (latest is None or row["confirmed"]["direction"] == latest["direction"]):
            latest = row["confirmed"]
        try:
            results.put_nowait(row)
        except queue.Full:
            pass
    cam.close()
    stop.wait()
    for shm in segments:
        shm.close()
        shm.unlink()


class PerceptionProcess:
    """Starts the worker (spawned: a clean interpreter) and hands results to the loop without blocking."""

    def __init__(self, cfg: dict):
        ctx = mp.get_context("spawn")
        self.pitch = ctx.Value("d", float("nan"), lock=False)
        # The loop writes the step it wants planned next (it starts step k: k + 1).
        self.want_step = ctx.Value("i", 0, lock=False)
        self.results: mp.Queue = ctx.Queue(maxsize=64)
        self._stop = ctx.Event()
        self.proc = ctx.Process(target=_worker, args=(cfg, self.pitch, self.want_step, self.results, self._stop),
                                name="exo-perception", daemon=True)

    def start(self) -> None:
        start_process(self.proc)

    def poll(self) -> list[dict]:
        out = []
        # empty() is one poll of the pipe; get_nowait() on an empty queue also takes a lock and raises.
        while not self.results.empty():
            try:
                out.append(self.results.get_nowait())
            except queue.Empty:
                break
        return out

    def stop(self) -> None:
        self._stop.set()
        self.proc.join(timeout=3.0)
        if self.proc.is_alive():
            self.proc.terminate()
