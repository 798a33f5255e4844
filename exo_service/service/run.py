"""The service: the control loop, perception beside it, safety, telemetry, systemd notification."""

from __future__ import annotations

import gc
import logging
import os
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from drivers.factory import make_imu, make_motors
from drivers.lifecycle import DriverError, LifecycleError, State
from exo_service.gait.plan import JOINTS

from . import workqueue
from .notify import Notifier
from .perception_worker import PerceptionProcess
from .resume import StandingMove
from .rtloop import (
    FixedRate,
    KeepAwake,
    freeze_heap,
    make_realtime,
    release_free_memory,
    restore_scheduling,
    thread_scheduling,
)
from .safety import SafetyLayer, SafetyLimits
from .scene import mock_scene_and_walk
from .statemachine import Mode, StateMachine
from .stepplan import StepPlan
from .supervisor import Supervisor

log = logging.getLogger("exo.service")
# Without a set duration, a run that ends in hold keeps the posture this long, then stops.
HOLD_BEFORE_EXIT_S = 3.0
# With commands on (telemetry.commands), this long: an operator may send "resume" once the fault has cleared.
HOLD_AWAITING_RESUME_S = 60.0
# CAN errors are counted over this long against safety.max_can_errors (at most MAX_CAN_ERRORS).
CAN_ERROR_WINDOW_S = 1.0
MAX_CAN_ERRORS = 1000
# A lost IMU is reopened this often.
IMU_RECONNECT_EVERY_S = 1.0
# Perception's first frame is expected within this long of the loop's start (or of a restart); its warm-up
# and the camera's start take a few seconds.
FIRST_FRAME_S = 15.0


@dataclass
class RunReport:
    summary: dict = field(default_factory=dict)


class ExoService:
    """Everything between the devices and the wearer's joints, for one run."""

    def __init__(self, cfg: dict, can_log: str | None = None, notifier: Notifier | None = None):
        self.cfg = cfg
        self.can_log = can_log
        self.notifier = notifier or Notifier()
        s = cfg["safety"]
        self.limits = SafetyLimits.from_degrees(s["hip_limits_deg"], s["knee_limits_deg"], s["max_joint_speed_rad_s"])
        self.safety = SafetyLayer(self.limits)
        self.sm = StateMachine()
        self.faults: list[dict] = []
        self.telemetry = None
        self.rig = None  # the mock devices' process, when the config asks for mocks
        self._loop: FixedRate | None = None  # made in start(), before the threads that share the interpreter
        self.imu = self.motors = None
        self.perception: PerceptionProcess | None = None
        self.recorder = None  # exo_service.record.recorder.Recorder, when recording or serving the live view
        self.recording: dict | None = None  # its summary
        self.plan_t0 = 0.0
        self.stairs: dict | None = None
        self.steps_climbed = 0
        self.frame_to_plan_ms: float | None = None
        # Where it went: the frame measured, the plan requested, waiting for the planner, planning, reaching the loop.
        self.frame_to_plan_parts_ms: dict[str, float] = {}
        self.planning_ms: dict[str, float] = {}  # per step, the planner's own time (step 1 once took 3.3 s)
        self.planned_steps: dict[str, dict] = {}  # per step, the rise and run it was planned for (mm)
        # The newest measurements' frame-to-result latency and compute time (ms), bounded for long runs.
        self.perception_latency_ms: deque[float] = deque(maxlen=100_000)
        self.perception_compute_ms: deque[float] = deque(maxlen=100_000)
        self.frames_measured = 0
        self.seq_range: tuple[int, int] | None = None  # the camera's sequence numbers, first and last measured
        self.last_frame_t = None
        self._last_cycle: float | None = None  # None until the loop's first cycle
        self._stop = threading.Event()
        self.setpoint = np.zeros(4)
        self.can_errors = 0  # all told, in the summary
        self.imu_reconnects = 0
        self._can_error_times: deque[float] = deque(maxlen=MAX_CAN_ERRORS)
        self._bus_errors_seen = 0
        self.step_plans: dict = {}
        self.current = None
        # Step 1's plan and the confirmation, each with when the loop got it: they come from two processes,
        # in either order, and the climb needs both.
        self._plan1: tuple[dict, float] | None = None
        self._confirmed: tuple[dict, float] | None = None
        self._active_faults: dict[str, bool] = {}  # kinds recorded since the last resume: held or not
        self._status_due = False  # a status to publish at the next cycle (after a fault)
        self._hold_since = 0.0
        # The loop's state between its steps (see run).
        self._imu_pitch = float("nan")
        self._imu_sample = self._motor_states = None
        self._motor_ok_since = time.monotonic()
        self._motor_bad_at = self._imu_bad_at = 0.0
        self._safe = (np.zeros(4), np.zeros(4))
        self._ready_sent = False
        self._last_finish: float | None = None
        self._dt = 1.0 / cfg["service"]["rate_hz"]
        self._decim = self._ping_every = 1
        self._running: FixedRate | None = None
        # Supervision: the workers' deaths, restarts and resumes.
        self.supervisor: Supervisor | None = None
        self._crash_dir = None
        self._restarts = 0
        self._restarting = False
        self._frames_awaited_since = time.monotonic()  # the loop's start, then each restart's end
        self._restarter: threading.Thread | None = None
        self._fresh_perception: PerceptionProcess | None = None
        self._retired: list[PerceptionProcess] = []
        self.worker_deaths: list[dict] = []
        self.resumes = 0
        self.resume_refusals: list[str] = []
        self._resume: StandingMove | None = None
        self._resume_t0 = 0.0

    # -- set-up -----------------------------------------------------------------------------------------

    def _fault(self, kind: str, message: str, hold: bool = True, once: bool = True) -> None:
        """Record, log and publish a fault; with ``hold``, hold the posture. ``once``: one record per kind
        until a resume (a silent motor keeps reporting, with a new age each time)."""
        # A kind recorded without a hold (a warning while standing) must not hide the same kind that holds.
        if once and kind in self._active_faults and (self._active_faults[kind] or not hold):
            return
        self._active_faults[kind] = self._active_faults.get(kind, False) or hold
        log.warning("fault: %s: %s", kind, message)
        self.faults.append({"kind": kind, "message": message, "t": time.time(), "t_mono": time.monotonic(),
                            "mode": self.sm.mode.value, "held": hold})
        self._status_due = True
        if not hold:
            return
        self.safety.hold(message)
        if self.sm.mode is not Mode.HOLD:
            self._hold_since = time.monotonic()
            self.sm.go(Mode.HOLD, message)

    def start(self) -> None:
        """Open the devices, telemetry and helper processes, and place the helper threads made here.

        Those threads (device readers, telemetry) share the interpreter with the
        loop, which waits whenever one of them holds it. With ``service.loop_cpu``
        set they run on the loop's CPU: one holding the GIL on a vCPU the host had
        descheduled stalled the loop for as long (a 50 ms watchdog fault in a bench
        run). With ``service.realtime`` they run SCHED_FIFO 10 below the loop, so that
        a process sharing the CPU (perception) cannot keep one from giving it back.
        """
        s = self.cfg["service"]
        if not self.cfg["camera"]["mount_height_mm"]:
            log.warning("camera.mount_height_mm is not set: a staircase whose nearest step is out of view "
                        "cannot be told from one that starts at the next step")
        # Compiling the loop's GIL-free spin holds the interpreter for about 0.2 s: before the device readers
        # start, which it kept from their bytes (an IMU gap of 177 ms at the start of a bench run).
        self._loop = FixedRate(s["rate_hz"], s["spin_s"])
        before = set(threading.enumerate())
        self._start()
        for t in threading.enumerate():
            if t not in before and t.native_id:
                self._place_helper(t)

    def _place_helper(self, thread: threading.Thread) -> list[str]:
        s = self.cfg["service"]
        return make_realtime(max(1, s["rt_priority"] - 10) if s["realtime"] else 0, s["loop_cpu"], thread.native_id,
                             f"thread {thread.name}")

    def _start(self) -> None:
        cfg = self.cfg
        scene, walk = mock_scene_and_walk(cfg)
        self.motors, mcfg = make_motors(cfg["motors_raw"], self.can_log, cfg["source"])
        self.kp, self.kd = mcfg["kp"], mcfg["kd"]
        mock_imu = cfg["imu"] if cfg["imu"]["driver"] == "mock" else None
        mock_motors = None
        if mcfg["mock"]:
            mock_motors = {"interface": mcfg["interface"], "channel": mcfg["channel"],
                           "motors": [(j.motor_id, j.ranges, j.to_motor(0.0)) for j in self.motors.joints.values()]}
        if mock_imu is not None or mock_motors is not None:
            from drivers.mockrig import MockRig

            self.rig = MockRig(walk, mock_imu, mock_motors, cfg["service"]["mocks_cpu"]).start()
        self.imu = make_imu(cfg["imu"], self.rig.imu_port if mock_imu is not None else None, cfg["source"])
        t = cfg["telemetry"]
        if t["enabled"]:
            from .telemetry import Telemetry

            self.telemetry = Telemetry(cfg["service"]["id"], t["mode"], t["listen"], t["connect"], t["commands"])
        self.imu.configure()
        self.imu.activate()
        self.motors.configure()
        self.motors.activate()
        if cfg["record"]["path"] or t["foxglove"]:
            from exo_service.record.recorder import Recorder

            self.recorder = Recorder(cfg["record"]["path"] or None, cfg, self, cfg["record"]["queue"]).start()
        self._crash_dir = tempfile.TemporaryDirectory(prefix="exo-crash-")
        self.supervisor = Supervisor()
        if self.rig is not None:
            self.supervisor.watch("mocks", self.rig.process)
        self.perception = PerceptionProcess(cfg, self._crash_dir.name, self._frame_sink())
        self.perception.start()
        for name, proc in self.perception.processes.items():
            self.supervisor.watch(name, proc, self.perception.crash_paths[name])
        self.scene = scene

    def stop(self) -> None:
        self._stop.set()
        if self.recorder is not None and self.recording is None:
            self.recording = self.recorder.close()
        for plan in self.step_plans.values():
            plan.close()
        if self.supervisor is not None:
            self.supervisor.close()  # stopping them now is on purpose
        if self._restarter is not None:
            self._restarter.join(timeout=5.0)
        workers = [self.perception, self._fresh_perception, *self._retired]
        for closer in (*[lambda w=w: w and w.stop() for w in workers], lambda: self.motors and self.motors.close(),
                       lambda: self.imu and self.imu.close(), lambda: self.rig and self.rig.stop(),
                       lambda: self.telemetry and self.telemetry.close(),
                       lambda: self._crash_dir and self._crash_dir.cleanup()):
            try:
                closer()
            except Exception as exc:  # noqa: BLE001 - shutting down: keep going
                log.warning("shutdown: %s", exc)
        # What the devices, workers, telemetry and recorder held is freed by now: back to the system with it.
        release_free_memory()

    # -- the loop ---------------------------------------------------------------------------------------

    def _watchdog(self) -> None:
        limit = self.cfg["safety"]["watchdog_s"]
        while not self._stop.wait(limit / 2):
            last = self._last_cycle
            if last is not None and time.monotonic() - last > limit and self.sm.mode is not Mode.HOLD:
                self._fault("watchdog", f"control loop silent for over {limit * 1e3:.0f} ms")
                try:
                    self.motors.write({n: (float(q), 0.0, self.kp, self.kd, 0.0)
                                       for n, q in zip(JOINTS, self.safety.last if self.safety.last is not None
                                                       else self.setpoint)})
                except Exception:  # noqa: BLE001
                    pass

    def _reconnect_imu(self) -> None:
        """Reopen an IMU whose device was lost (its state is error) once a second, off the loop's thread: opening
        it listens for the sensor for a quarter second. Its fault's hold stays until a resume."""
        last_failure = None
        while not self._stop.wait(IMU_RECONNECT_EVERY_S):
            if self.imu.state is not State.ERROR:
                continue
            try:
                self.imu.configure()
                self.imu.activate()
            except (DriverError, LifecycleError) as exc:
                if str(exc) != last_failure:  # once per reason, not once a second
                    log.warning("imu: not back yet: %s", exc)
                    last_failure = str(exc)
                continue
            last_failure = None
            self.imu_reconnects += 1
            log.warning("imu: reconnected to %s", self.imu.port)

    def run(self, duration_s: float | None = None, give_up_s: float | None = None) -> dict:
        """Run the loop: for ``duration_s`` (None: the config's; 0: until the climb is done or a hold has
        lasted HOLD_BEFORE_EXIT_S), and never beyond ``give_up_s`` when given. The summary."""
        cfg = self.cfg
        s = cfg["service"]
        rate = s["rate_hz"]
        self._dt = 1.0 / rate
        duration = duration_s if duration_s is not None else s["duration_s"]
        loop = self._loop if self._loop is not None else FixedRate(rate, s["spin_s"])
        self._loop = None  # a second run starts from a fresh loop
        self._running = loop
        watchdog = threading.Thread(target=self._watchdog, name="loop-watchdog", daemon=True)
        watchdog.start()
        # Placed as the helpers are: left SCHED_OTHER on any CPU it could be preempted holding the GIL.
        self._place_helper(watchdog)
        reconnect = threading.Thread(target=self._reconnect_imu, name="imu-reconnect", daemon=True)
        reconnect.start()
        self._place_helper(reconnect)
        # A full collection takes tens of milliseconds: done before this thread outranks the helpers on its CPU
        # (at SCHED_FIFO it kept the IMU reader off the CPU for 67 ms). Frozen, what is loaded stays out of
        # collections; with the collector off, the loop never pauses for one.
        freeze_heap()
        gc.disable()
        saved_scheduling = thread_scheduling()
        notes = make_realtime(s["rt_priority"] if s["realtime"] else 0, s["loop_cpu"])
        kernel_work = workqueue.note(s["perception_cpu"], workqueue.unbound_cpus(), os.cpu_count() or 1)
        if kernel_work:
            # A warning where timing is meant to hold (realtime); on a demo machine, a note.
            log.log(logging.WARNING if s["realtime"] else logging.INFO, kernel_work)
            notes.append(kernel_work)
        awake = None
        if s["keep_cpu_awake"]:
            awake = KeepAwake(s["loop_cpu"])
            notes.append(awake.start())
        # Other threads (device readers, mocks, telemetry) give the interpreter back within 100 us.
        sys.setswitchinterval(0.0001)
        self._decim = max(1, cfg["telemetry"]["decimation"])
        self._ping_every = max(1, int((self.notifier.watchdog_interval_s() or 0.5) * rate))
        t_start = time.monotonic()
        self._motor_ok_since = t_start
        self._frames_awaited_since = t_start
        loop.start()
        try:
            while not self._stop.is_set():
                loop.wait()
                now = time.monotonic()
                self._last_cycle = now
                elapsed = now - t_start
                # As ros2_control's controller manager: read the devices, update, write; here the workers'
                # results and the state machine are the update.
                self._read(now, elapsed)
                self._supervise(now)
                self._take_results(now)
                q = self._update(now)
                self._write(q)
                if self.recorder is not None:
                    self.recorder.cycle(now, loop.k, *self._safe, self._motor_states, self._imu_pitch,
                                        self._imu_sample)
                self._publish(loop)
                if self._done(now, elapsed, duration, give_up_s):
                    break
        finally:
            # Frozen objects are never collected: this run's own (the service, its threads' cycles) would
            # outlive it, 10-20 MB a run in a soak of many runs in one process.
            gc.unfreeze()
            gc.enable()
            self._stop.set()
            if awake is not None:
                awake.stop()
            restore_scheduling(saved_scheduling)
        if self.telemetry:
            self.telemetry.push("status", self.status(loop))
        run_s = time.monotonic() - t_start
        if self.recorder is not None:
            self.recording = self.recorder.close()
        return self.summary(loop, run_s, notes)

    def _frame_sink(self):
        return self.recorder.frame_sink() if self.recorder else None

    # -- the cycle's steps ------------------------------------------------------------------------------

    def _read(self, now: float, elapsed: float) -> None:
        """The IMU and the motors: their samples, and the faults their silence or errors are."""
        safety_cfg = self.cfg["safety"]
        st_imu, sample = self.imu.read()
        self._imu_sample = sample
        if st_imu.ok:
            self._imu_pitch = self.imu.camera_pitch_down_rad(sample)
            self.perception.pitch.value = self._imu_pitch
        elif (sample is None or now - sample.t > safety_cfg["imu_timeout_s"]) and elapsed > 1.0:
            # _*_bad_at: when a device last met its fault's condition (a resume waits for it to stay clear).
            self._imu_bad_at = now
            self._fault("imu", st_imu.message)
        st_mot, self._motor_states = self.motors.read()
        msg = st_mot.message
        # Error frames alone say nothing of the motors' replies: their silence is timed on its own.
        if st_mot.ok or not ("no reply" in msg or "receive failed" in msg):
            self._motor_ok_since = now
        if not st_mot.ok:
            if "error code" in msg:
                self._motor_bad_at = now
                self._fault("motor", msg)
            if self.motors.bus_off:
                # No command reaches a motor: each holds its last one. Nothing to wait for.
                self._motor_bad_at = now
                self._fault("can", f"motors: {msg}")
            new = self.motors.bus_errors - self._bus_errors_seen + ("receive failed" in msg)
            self._bus_errors_seen = self.motors.bus_errors
            self._can_error(now, new, msg)
            if now - self._motor_ok_since > safety_cfg["motor_timeout_s"]:
                self._motor_bad_at = now
                self._fault("motor", msg)
        if self.motors.log_error is not None:
            # The log is the run's record, not its safety: a fault to see, the wearer is not held for it.
            self._fault("can-log", self.motors.log_error, hold=False)

    def _can_error(self, now: float, count: int, message: str) -> None:
        """``count`` CAN errors (error frames, failed sends or receives) now: ``safety.max_can_errors`` of
        them within CAN_ERROR_WINDOW_S is a fault (a lone error is retransmitted by the controller)."""
        if count <= 0:
            return
        self.can_errors += count
        window = self._can_error_times
        window.extend([now] * min(count, window.maxlen))
        while window and now - window[0] > CAN_ERROR_WINDOW_S:
            window.popleft()
        if len(window) >= self.cfg["safety"]["max_can_errors"]:
            self._motor_bad_at = now
            self._fault("can", f"{len(window)} CAN errors within {CAN_ERROR_WINDOW_S:g} s: {message}")

    def _supervise(self, now: float) -> None:
        """Worker deaths: a fault with its cause; climbing, a hold at once; else a restart, if any is left."""
        if self._fresh_perception is not None:  # a restart done by the restarter thread
            self.perception, self._fresh_perception = self._fresh_perception, None
            self.perception.pitch.value = self._imu_pitch
            self._frames_awaited_since = now
        for death in self.supervisor.deaths():
            self.worker_deaths.append({"worker": death.worker, "pid": death.pid, "exitcode": death.exitcode,
                                       "cause": death.cause, "where": death.where, "mode": self.sm.mode.value,
                                       "t_mono": death.t_mono})
            if death.worker == "mocks":
                self._fault("mocks", death.message.replace("mocks process", "mock devices' process", 1), once=False)
                continue
            climbing = self.sm.mode in (Mode.CLIMBING, Mode.RESUMING)
            exhausted = self._restarts >= self.cfg["service"]["worker_restarts"]
            if exhausted:
                self._fault("worker", f"{death.message}; {self._restarts} restarts spent: no further climb",
                            once=False)
            else:
                self._fault("worker", death.message, hold=climbing, once=False)
                self._restart_workers(f"{death.worker} died")

    def _take_results(self, now: float) -> None:
        """The perception worker's measurements and faults, and the planner's plans."""
        s = self.cfg["service"]
        for res in self.perception.poll():
            if res["kind"] == "plan":
                plan = StepPlan(res)
                if self._restarting or self._fresh_perception is not None or \
                        self.sm.mode in (Mode.HOLD, Mode.RESUMING):
                    continue  # a plan for a climb that is off
                self.step_plans[plan.step] = plan
                self.planning_ms[str(plan.step)] = (res["t_done"] - res["t_started"]) * 1e3
                self.planned_steps[str(plan.step)] = {"rise_mm": res["rise_mm"], "run_mm": res["run_mm"],
                                                      "duration_s": round(res["duration"], 3)}
                if plan.step == 1:
                    self._plan1 = res, time.monotonic()
                continue
            if res["kind"] == "fault":
                kind = "gait" if res["message"].startswith("gait") else "camera"
                if kind == "gait" or self.sm.mode in (Mode.CLIMBING, Mode.CONFIRMED):
                    self._fault(kind, res["message"])
                elif "camera" in res["message"]:
                    # Standing, nothing to hold for; no staircase is confirmed without its frames.
                    self._fault(kind, f"{res['message']} (standing: no climb until frames return)", hold=False)
                continue
            if self._restarting or self._fresh_perception is not None:
                continue  # the old worker's last frames: the new one's silence is timed from its first
            self.last_frame_t = now
            if self._active_faults.get("camera") is False:
                del self._active_faults["camera"]  # frames are back: a later silence is reported again
            self.perception_latency_ms.append((res["t_done"] - res["t_frame"]) * 1e3)
            self.perception_compute_ms.append(res["compute_ms"])
            self.frames_measured += 1
            self.seq_range = (res["seq"] if self.seq_range is None else self.seq_range[0], res["seq"])
            if self.telemetry:
                self.telemetry.push("stairs", {k: res.get(k) for k in (
                    "detected", "direction", "riser_height_mm", "tread_depth_mm", "steps",
                    "distance_to_first_step_mm", "confidence", "reason", "seq", "compute_ms")})
            if res.get("confirmed") and self.sm.mode is Mode.STANDING and not self._restarting and \
                    self._fresh_perception is None:
                self.stairs = res["confirmed"]
                self._confirmed = res, time.monotonic()
                self.sm.go(Mode.CONFIRMED, f"{self.stairs['direction']} "
                           f"{self.stairs['riser_height_mm']:.0f} x {self.stairs['tread_depth_mm']} mm")
        if self.frame_to_plan_ms is None and self._plan1 and self._confirmed:
            self._note_frame_to_plan()
        if self.sm.mode is Mode.CONFIRMED and 1 in self.step_plans:
            commanded = self.telemetry is not None and self.telemetry.climb_requested.is_set()
            if s["step_trigger"] == "auto" or commanded:
                self.sm.go(Mode.CLIMBING, "auto" if s["step_trigger"] == "auto" else "command")
                self.current, self.plan_t0 = self.step_plans[1], now
                self.perception.want_step.value = 2
        self._check_camera(now)

    def _check_camera(self, now: float) -> None:
        """The camera's silence: a hold while stairs are confirmed or climbing; standing, a fault without a
        hold (no staircase is confirmed without frames), and so is no first frame in FIRST_FRAME_S."""
        if self._restarting or self._fresh_perception is not None:
            return  # no frames while the workers restart
        standing = " (standing: no climb until frames return)"
        if self.last_frame_t is None:
            if self.sm.mode is Mode.STANDING and now - self._frames_awaited_since > FIRST_FRAME_S:
                self._fault("camera", f"no camera frame in the first {FIRST_FRAME_S:.0f} s{standing}", hold=False)
            return
        if now - self.last_frame_t > self.cfg["safety"]["camera_timeout_s"]:
            silent = f"no camera frame for {(now - self.last_frame_t) * 1e3:.0f} ms"
            if self.sm.mode in (Mode.CLIMBING, Mode.CONFIRMED):
                self._fault("camera", silent)
            elif self.sm.mode is Mode.STANDING:
                self._fault("camera", silent + standing, hold=False)

    def _update(self, now: float):
        """The wanted setpoint (rad, JOINTS order) as the state machine has it; a hold's resume begins here."""
        mode = self.sm.mode
        if mode is Mode.CLIMBING:
            tp = now - self.plan_t0
            q, _ = self.current.query(tp)
            if tp >= self.current.duration:
                # The step is done: the next one if it is planned, else stand on this tread.
                self.steps_climbed = self.current.step
                nxt = self.step_plans.get(self.current.step + 1)
                if self.steps_climbed >= self.current.count:
                    self.sm.go(Mode.FINISHED, f"{self.steps_climbed} steps")
                    self._last_finish = now
                elif nxt is not None:
                    self.current, self.plan_t0 = nxt, now
                    self.perception.want_step.value = nxt.step + 1
            return q
        if mode is Mode.FINISHED:
            return self.current.query(self.current.duration)[0]
        if mode is Mode.HOLD and self.telemetry is not None and self.telemetry.resume_requested.is_set():
            self.telemetry.resume_requested.clear()
            self._try_resume(now)
        if self.sm.mode is Mode.RESUMING:
            tr = now - self._resume_t0
            q = self._resume.query(tr)
            if tr >= self._resume.duration:
                self.sm.go(Mode.STANDING, "standing posture reached")
                self.setpoint = self._resume.goal
            return q
        return self.setpoint

    def _write(self, q) -> None:
        """The setpoint through the safety layer, to the motors."""
        safe_q, safe_v = self.safety.filter(np.asarray(q, float), self._dt)
        self._safe = safe_q, safe_v
        if self.safety.holding and self.sm.mode is not Mode.HOLD:
            # The layer refused a setpoint (a non-finite one): a fault like any other, published.
            self._fault("safety", self.safety.faults[-1])
        if self.sm.mode is not Mode.RESUMING:
            self.setpoint = q
        st_w = self.motors.write({n: (float(safe_q[k]), float(safe_v[k]), self.kp, self.kd, 0.0)
                                  for k, n in enumerate(JOINTS)})
        if not st_w.ok:
            self._can_error(time.monotonic(), 1, st_w.message)

    def _publish(self, loop: FixedRate) -> None:
        """Telemetry every ``telemetry.decimation`` cycles (status at once after a fault), and systemd."""
        k = loop.k
        if self.telemetry and (k % self._decim == 0 or self._status_due):
            safe_q, safe_v = self._safe
            states, sample = self._motor_states, self._imu_sample
            if k % self._decim == 0:
                self.telemetry.push("joints/setpoint", {"q": safe_q.tolist(), "qd": safe_v.tolist(),
                                                        "joints": list(JOINTS)})
                self.telemetry.push("joints/state", {n: {"q": states[n].position_rad,
                                                          "qd": states[n].velocity_rad_s,
                                                          "error": states[n].error_code} for n in JOINTS})
                if sample is not None:
                    self.telemetry.push("imu", {"pitch_down_rad": self._imu_pitch, "age_s": self._last_cycle -
                                                sample.t})
            if k % (self._decim * 10) == 0 or self._status_due:
                self._status_due = False
                self.telemetry.push("status", self.status(loop))
        if not self._ready_sent:
            self.notifier.ready()
            self.notifier.status("control loop running")
            self._ready_sent = True
        if k % self._ping_every == 0 and self.sm.mode is not Mode.HOLD:
            self.notifier.watchdog()

    def _done(self, now: float, elapsed: float, duration: float, give_up_s: float | None) -> bool:
        if duration and elapsed >= duration:
            return True
        if give_up_s is not None and elapsed >= give_up_s:
            log.warning("run given up after %.0f s in %s", elapsed, self.sm.mode.value)
            return True
        if not duration and self._last_finish is not None and now - self._last_finish > 1.0:
            return True
        wait = HOLD_AWAITING_RESUME_S if self.telemetry is not None and self.telemetry.commands else HOLD_BEFORE_EXIT_S
        return bool(not duration and self.sm.mode is Mode.HOLD and self._active_faults and
                    now - self._hold_since > wait)

    # -- supervision and resume -------------------------------------------------------------------------

    def _restart_workers(self, why: str) -> None:
        """Stop what is left of the perception and planner processes and start new ones, in a thread: the loop
        stands meanwhile, without plans. After ``service.worker_restarts`` restarts there is no other."""
        self._restarting = True
        self._restarts += 1
        self.last_frame_t = None  # no frames while the workers restart: their silence is timed from the first
        n = self._restarts
        self.step_plans.clear()
        self._plan1 = self._confirmed = None
        self.stairs = None
        if self.sm.mode is Mode.CONFIRMED:
            self.sm.go(Mode.STANDING, f"workers restarting ({why})")
        old = self.perception
        for name in PerceptionProcess.NAMES:
            self.supervisor.unwatch(name)
        delay = self.cfg["service"]["restart_backoff_s"] * 2 ** (n - 1)

        def restart():
            try:
                old.stop(timeout_s=0.5)
                if self._stop.wait(delay):
                    return
                cfg = dict(self.cfg, scene=dict(self.cfg["scene"], _walk_arrived=True))  # see scene.py
                fresh = PerceptionProcess(cfg, self._crash_dir.name, self._frame_sink())
                fresh.start()
                for name, proc in fresh.processes.items():
                    self.supervisor.watch(name, proc, fresh.crash_paths[name])
                self._retired.append(old)
                self._fresh_perception = fresh
                log.info("workers restarted (%d of at most %d): %s", n, self.cfg["service"]["worker_restarts"], why)
            finally:
                self._restarting = False

        self._restarter = threading.Thread(target=restart, name="restarter", daemon=True)
        self._restarter.start()

    def healthy(self, now: float) -> str | None:
        """None when every device and worker has been well for ``safety.resume_healthy_s``, else what is not."""
        need = self.cfg["safety"]["resume_healthy_s"]
        if now - self._imu_bad_at < need:
            return "the IMU"
        if now - self._motor_bad_at < need:
            return "the motors"
        if self._restarting or self._fresh_perception is not None:
            return "the workers (restarting)"
        if any(not p.is_alive() for p in self.perception.processes.values()):
            return "the workers (not running)"
        if self.rig is not None and not self.rig.process.is_alive():
            return "the mock devices"
        if self.last_frame_t is None or now - self.last_frame_t > self.cfg["safety"]["camera_timeout_s"]:
            return "the camera (no frame measured lately)"
        return None

    def _try_resume(self, now: float) -> None:
        not_yet = self.healthy(now)
        if not_yet is not None:
            log.warning("resume refused: %s not well yet", not_yet)
            self.resume_refusals.append(f"{not_yet} not well yet")
            self._status_due = True
            return
        sf, g = self.cfg["safety"], self.cfg["gait"]
        start = self.safety.last if self.safety.last is not None else np.asarray(self.setpoint, float)
        self._resume = StandingMove(start, np.zeros(len(JOINTS)),
                                    min(sf["max_joint_speed_rad_s"], g["max_joint_speed_rad_s"]),
                                    sf["max_joint_accel_rad_s2"], sf["max_joint_jerk_rad_s3"])
        self._resume_t0 = now
        self._active_faults.clear()
        self.safety.release()
        self.current = None
        self.sm.go(Mode.RESUMING, f"command; {self._resume.duration:.2f} s to the standing posture")
        self.resumes += 1
        # A new climb needs perception's and the planner's state afresh (what was confirmed, what planned).
        self._restart_workers("resume")
        self._restarts -= 1  # not a death
        self._status_due = True

    def _note_frame_to_plan(self) -> None:
        self.frame_to_plan_ms, self.frame_to_plan_parts_ms = frame_to_plan(*self._plan1, *self._confirmed)
        log.info("first step planned %.1f ms after its frame (%s; %.1f s long)", self.frame_to_plan_ms,
                 ", ".join(f"{k} {v:.1f}" for k, v in self.frame_to_plan_parts_ms.items()),
                 self._plan1[0]["duration"])

    def status(self, loop: FixedRate) -> dict:
        st = loop.stats()
        return {"state": self.sm.mode.value, "loop_rate_hz": st.get("rate_hz"),
                "jitter_p99_ms": st.get("jitter_p99_ms"), "overruns": st.get("overruns"),
                "late_starts": st.get("late_starts"),
                "faults": [f["message"] for f in self.faults], "worker_restarts": self._restarts,
                "resume_refused": self.resume_refusals[-1] if self.resume_refusals else None,
                "steps_climbed": self.steps_climbed}

    def summary(self, loop: FixedRate, run_s: float, notes: list[str]) -> dict:
        st = loop.stats()
        sc = self.cfg["scene"]
        joints = list(self.motors.joints.values())
        lat = self.perception_latency_ms
        return {
            "run_s": run_s, "loop_rate_hz": st.get("rate_hz"), "jitter_p50_ms": st.get("jitter_p50_ms"),
            "jitter_p99_ms": st.get("jitter_p99_ms"), "jitter_p999_ms": st.get("jitter_p999_ms"),
            "overruns": st.get("overruns"), "missed_deadlines": st.get("missed"),
            "late_starts": st.get("late_starts"), "late_fraction": st.get("late_fraction"),
            "missed_fraction": st.get("missed_fraction"), "cycle_work_p50_ms": st.get("cycle_work_p50_ms"),
            "cycle_work_p99_ms": st.get("cycle_work_p99_ms"), "state": self.sm.mode.value,
            "steps_climbed": self.steps_climbed,
            "stairs": None if self.stairs is None else {
                "riser_height_mm": self.stairs["riser_height_mm"], "tread_depth_mm": self.stairs["tread_depth_mm"],
                "direction": self.stairs["direction"], "distance_to_first_step_mm":
                    self.stairs["distance_to_first_step_mm"]},
            "scene": {"riser_height_mm": sc["rise_mm"], "tread_depth_mm": sc["run_mm"], "steps": sc["steps"],
                      "direction": sc["direction"], "rises_mm": sc["rises_mm"] or [sc["rise_mm"]] * sc["steps"]},
            "motor_limits_rad": {str(j.motor_id): sorted([j.to_motor(float(self.limits.lower[k])),
                                                          j.to_motor(float(self.limits.upper[k]))])
                                 for k, j in enumerate(joints)},
            "motor_max_speed_rad_s": {str(j.motor_id): abs(j.gear_ratio) * self.limits.max_speed_rad_s
                                      for j in joints},
            "encoding_position_range_rad": {str(j.motor_id): [j.ranges.p_min, j.ranges.p_max] for j in joints},
            "frame_to_plan_ms": self.frame_to_plan_ms, "frame_to_plan_parts_ms": self.frame_to_plan_parts_ms,
            "planning_ms": self.planning_ms, "planned_steps": self.planned_steps,
            "perception_latency_ms_p50": float(np.median(lat)) if lat else None,
            "frames_measured": self.frames_measured,
            # By the camera's sequence numbers, from the first frame measured to the last: those it offered
            # that perception skipped (busy when they came) are the difference.
            "frames_offered": self.seq_range[1] - self.seq_range[0] + 1 if self.seq_range else 0,
            "faults": self.faults, "safety": {"clamps": self.safety.clamps, "rate_limits": self.safety.rate_limits},
            # Frames this node sent that a receiver's full queue dropped (the exo_unix bus counts them).
            "can_frames_dropped": getattr(getattr(self.motors, "bus", None), "overruns", None),
            "can_errors": self.can_errors,
            "imu_reconnects": self.imu_reconnects,
            "can_log": self.motors.log_summary(),
            "recording": self.recording,
            "realtime": notes, "transitions": [[round(t, 3), a, b] for t, a, b in self.sm.history],
            "worker_deaths": self.worker_deaths, "worker_restarts": self._restarts, "resumes": self.resumes,
            "resume_refusals": self.resume_refusals,
        }


def frame_to_plan(plan: dict, plan_at: float, confirmed: dict, confirmed_at: float) -> tuple[float, dict]:
    """Milliseconds from the confirming frame to the loop holding both its confirmation and step 1's plan
    (each got at ``*_at``, monotonic s), and their parts: measured, requested, queued, planned, delivered.

    The two come from two processes, in either order; until the loop has both it cannot climb.
    """
    ready = max(plan_at, confirmed_at)
    parts = {"measured": (confirmed["t_done"] - confirmed["t_frame"]) * 1e3,
             "requested": (plan["t_requested"] - confirmed["t_done"]) * 1e3,
             "queued": (plan["t_started"] - plan["t_requested"]) * 1e3,
             "planned": (plan["t_done"] - plan["t_started"]) * 1e3,
             "delivered": (ready - plan["t_done"]) * 1e3}
    return (ready - confirmed["t_frame"]) * 1e3, parts


def run_service(cfg: dict, duration_s: float | None = None, can_log: str | None = None) -> dict:
    svc = ExoService(cfg, can_log)
    try:
        svc.start()
        return svc.run(duration_s)
    except DriverError as exc:
        raise SystemExit(f"exo-service: {exc}") from None
    finally:
        svc.stop()


