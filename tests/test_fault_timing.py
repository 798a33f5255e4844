"""Time from a device's fault to the hold, at the configured timeouts (the demo's and the exoskeleton's).

The loop runs as in service; its devices are in-process fakes whose fault starts at a known
instant, so the time to the hold is the service's own detection, not a mock's. This host stops its
vCPUs now and then (up to 1.8 s a minute): each case runs three times; every hold must come no sooner
than the timeout, and the quickest within a bound of it (a pause only ever delays a hold).
"""

import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from drivers.factory import make_motors
from drivers.lifecycle import State, Status
from exo_service.service.config import load_config
from exo_service.service.run import ExoService

REPO = Path(__file__).resolve().parents[1]


class FakeImu:
    """What the loop uses of drivers.imu.serial_imu.WitMotionImu: read, the pitch, its lifecycle state."""

    state = State.ACTIVE

    def __init__(self, fault_at):
        self.fault_at = fault_at
        self.sample = SimpleNamespace(t=time.monotonic())
        self.last_ok = None

    def read(self):
        now = time.monotonic()
        if now < self.fault_at:
            self.sample = SimpleNamespace(t=now)
            self.last_ok = now
            return Status(True), self.sample
        return Status(False, "imu: no sample"), self.sample  # the last one, ageing

    def camera_pitch_down_rad(self, sample):
        return 0.9

    def close(self):
        pass


class FakeMotors:
    """What the loop uses of drivers.motors.can_motors.CanMotors: read, write, the bus's state, the log's."""

    bus_off, bus_errors, log_error = False, 0, None

    def __init__(self, joints, fault_at, stall_s=0.0):
        self.joints, self.fault_at, self.stall_s = joints, fault_at, stall_s
        self.last_ok = None
        state = SimpleNamespace(position_rad=0.0, velocity_rad_s=0.0, error_code=0)
        self.states = {n: state for n in ("left_hip", "left_knee", "right_hip", "right_knee")}

    def read(self):
        if time.monotonic() >= self.fault_at:
            if self.stall_s:
                stall, self.stall_s = self.stall_s, 0.0
                self.last_ok = time.monotonic()  # the loop's last sign of life, as the watchdog sees it
                time.sleep(stall)  # the loop blocked in a read: the watchdog's case
                return Status(True), self.states
            if self.fault_at:
                return Status(False, "motors: no reply from motor 2"), self.states
        self.last_ok = time.monotonic()
        return Status(True), self.states

    def write(self, commands):
        return Status(True)

    def log_summary(self):
        return None

    def close(self):
        pass


class FakePerception:
    def __init__(self):
        self.pitch, self.want_step = SimpleNamespace(value=0.0), SimpleNamespace(value=0)
        self.processes = {}

    def poll(self):
        return []

    def stop(self, timeout_s=0.0):
        pass


class NoDeaths:
    def deaths(self):
        return []

    def close(self):
        pass


def _hold_after(cfg, device, delay_s=1.2):
    """Seconds from the last good reading (the loop's last cycle, for the watchdog) to the hold, in one run
    of the loop (a cycle the host delays before the fault's start moves that reading earlier)."""
    svc = ExoService(cfg)
    fault_at = time.monotonic() + delay_s
    motors, _ = make_motors(cfg["motors_raw"], None, cfg["source"])
    svc.imu = FakeImu(fault_at if device == "imu" else float("inf"))
    svc.motors = FakeMotors(motors.joints, fault_at if device == "motor" else float("inf"),
                            stall_s=0.3 if device == "watchdog" else 0.0)
    if device == "watchdog":
        svc.motors.fault_at = fault_at
    svc.kp = svc.kd = 1.0
    svc.perception, svc.supervisor = FakePerception(), NoDeaths()
    summary = svc.run(delay_s + 0.5)
    svc._stop.set()
    assert summary["state"] == "hold", summary["faults"]
    kind = {"imu": "imu", "motor": "motor", "watchdog": "watchdog"}[device]
    assert summary["faults"][0]["kind"] == kind, summary["faults"]
    last_ok = (svc.imu if device == "imu" else svc.motors).last_ok
    return summary["faults"][0]["t_mono"] - last_ok


# The service ignores the IMU for its first second (the mock's first bytes): faults start after it.
@pytest.mark.parametrize(("config", "device"), [("mock.toml", "motor"), ("mock.toml", "imu"), ("mock.toml", "watchdog"),
                                                ("exoskeleton.toml", "motor"), ("exoskeleton.toml", "imu")])
def test_time_from_a_fault_to_the_hold_at_the_configured_timeouts(config, device):
    cfg = load_config(REPO / "config" / "mock.toml")
    sf = cfg["safety"]
    if config == "exoskeleton.toml":  # its safety section (or the defaults it keeps): 20 / 100 / 50 ms
        sf.update(load_config_safety(REPO / "config" / config))
    timeout = {"motor": sf["motor_timeout_s"], "imu": sf["imu_timeout_s"], "watchdog": sf["watchdog_s"]}[device]
    cfg["service"].update(realtime=False, loop_cpu=-1, keep_cpu_awake=False)
    cfg["telemetry"]["enabled"] = False
    cycle = 1.0 / cfg["service"]["rate_hz"]
    took = [_hold_after(cfg, device) for _ in range(3)]
    # The watchdog looks every half limit; the others every cycle.
    slack = (0.5 * timeout if device == "watchdog" else 2 * cycle) + 0.015
    assert all(t >= timeout for t in took), (timeout, took)
    assert min(took) <= timeout + slack, (timeout, took)
    assert threading.active_count() < 50


def load_config_safety(path):
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    from exo_service.service.config import SERVICE_KEYS

    raw = tomllib.loads(Path(path).read_text()).get("safety", {})
    return {k: raw.get(k, key.default) for k, key in SERVICE_KEYS["safety"].items()}


def test_the_configured_timeouts_are_those_the_issue_states():
    cfg = load_config(REPO / "config" / "mock.toml")["safety"]
    assert (cfg["motor_timeout_s"], cfg["imu_timeout_s"], cfg["watchdog_s"]) == (0.05, 0.25, 0.05)
    exo = load_config_safety(REPO / "config" / "exoskeleton.toml")
    assert (exo["motor_timeout_s"], exo["imu_timeout_s"]) == (0.02, 0.1)
