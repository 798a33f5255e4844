"""The service end to end on mock drivers: a climb, and faults that end in a safe hold."""

import json
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.config import ConfigError
from exo_service.service.config import load_config
from exo_service.service.run import ExoService
from tests.waiting import wait_for

REPO = Path(__file__).resolve().parents[1]
STALL_PROOF_S = 0.5  # the loop watchdog's, the motor's and the IMU's timeouts in these tests (see _config)
CAMERA_STALL_PROOF_S = 1.5  # the camera's


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _config(tmp_path, replace=(), **overrides):
    """config/mock.toml with a short, quick climb, a free zenoh port, the given overrides (lines added to a
    section) and replacements ((old, new) pairs of text)."""
    text = (REPO / "config" / "mock.toml").read_text()
    port = _free_port()
    text = text.replace('listen = ["tcp/127.0.0.1:7447"]', f'listen = ["tcp/127.0.0.1:{port}"]')
    text = text.replace('channel = "/tmp/exo-stairs-mock-can"', f'channel = "{tmp_path / "can"}"')
    # A brisker gait than the demo's, so that the climb takes seconds, not half a minute.
    text = text.replace("max_joint_speed_rad_s = 3.0\nmax_joint_accel_rad_s2 = 30.0",
                        "max_joint_speed_rad_s = 6.0\nmax_joint_accel_rad_s2 = 200.0")
    text = text.replace("knee_limits_deg = [0, 120]\nmax_joint_speed_rad_s = 3.0",
                        "knee_limits_deg = [0, 120]\nmax_joint_speed_rad_s = 6.0")
    # This VM's host stops its vCPUs now and then: for ~60 ms in CI (the loop's watchdog and every motor's
    # timeout fired together), and here, on a day it stole up to 1.8 s a minute, the IMU went 252 ms without
    # a sample. The demo's limits (50, 50 and 250 ms) would make any test here end in such a hold; these
    # tests are about the faults they inject, so the limits clear a host stall.
    # test_a_stalled_loop_is_caught_by_the_watchdog checks the watchdog itself.
    stall_proof = [("motor_timeout_s = 0.05 ", f"motor_timeout_s = {STALL_PROOF_S} "),
                   ("watchdog_s = 0.05\n", f"watchdog_s = {STALL_PROOF_S}\n"),
                   ("imu_timeout_s = 0.25 ", f"imu_timeout_s = {STALL_PROOF_S} "),
                   # Perception's frames, rendered and measured on a CPU shared with the mocks, came 504 ms
                   # apart in a loaded soak run: the demo's 0.5 s is kept by the stall test only.
                   ("camera_timeout_s = 0.5\n", f"camera_timeout_s = {CAMERA_STALL_PROOF_S}\n")]
    for old, new in [*replace, *stall_proof]:
        assert old in text, old
        text = text.replace(old, new)
    for section, lines in overrides.items():
        text = text.replace(f"[{section}]\n", f"[{section}]\n{lines}\n", 1)
    path = tmp_path / "exo.toml"
    path.write_text(text)
    return load_config(path), port


def _watch_status(port, seen, key="status"):
    import zenoh

    from exo_service.service.telemetry import zenoh_config

    session = zenoh.open(zenoh_config("peer", [], [f"tcp/127.0.0.1:{port}"]))
    session.declare_subscriber(f"exo/exo1/{key}", lambda s: seen.append(json.loads(s.payload.to_bytes())))
    return session


GIVE_UP_S = 120.0  # a run that has not ended by then fails its test (a host that slow says so), never hangs


class _Side:
    """A test's action in a thread beside the service's loop; what it raises is raised on the main thread."""

    def __init__(self, action, svc):
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(action, svc), daemon=True)
        self._thread.start()

    def _run(self, action, svc):
        try:
            action(svc)
        except BaseException as exc:  # noqa: BLE001 - re-raised in check()
            self.error = exc

    def check(self, timeout_s: float = 10.0) -> None:
        self._thread.join(timeout_s)
        assert not self._thread.is_alive(), "the test's side action did not end"
        if self.error is not None:
            raise self.error


def _wait_for(cond, timeout_s=GIVE_UP_S, every_s=0.02) -> bool:
    return wait_for(cond, timeout_s, every_s)


def _run(cfg, tmp_path, duration, inject=None, port=None, give_up_s=GIVE_UP_S):
    """One service run; ``duration`` None: until the climb is done or a hold has lasted (run's default)."""
    log = tmp_path / "can.log"
    svc = ExoService(cfg, can_log=str(log))
    seen, session, side = [], None, None
    try:
        svc.start()
        if port:
            session = _watch_status(port, seen)
        if inject:
            side = _Side(inject, svc)
        summary = svc.run(0.0 if duration is None else duration, give_up_s)
    finally:
        svc.stop()
        time.sleep(0.3)
        if session:
            session.close()
    if side is not None:
        side.check()
    return summary, log, seen


def _decode_position(data: bytes, p_min: float, p_max: float) -> float:
    """A MIT-mode command's position (motor rad), decoded here from the frame's bytes (not by the driver)."""
    raw = (data[0] << 8) | data[1]
    return p_min + raw * (p_max - p_min) / 65535.0


def _commands(log, cfg):
    """Per motor id, the commanded positions (motor rad) in the candump log, in order."""
    ranges = {j["id"]: (j["p_min"], j["p_max"]) for j in cfg["joints"].values()}
    specials = {bytes([0xFF] * 7 + [x]) for x in (0xFC, 0xFD, 0xFE)}  # enter, exit, zero
    out = {}
    for line in Path(log).read_text().splitlines():
        parts = line.split()
        if len(parts) < 4 or parts[-1] != "T":
            continue
        can_id, data = parts[2].split("#")
        data = bytes.fromhex(data)
        if data in specials or int(can_id, 16) not in ranges:
            continue
        out.setdefault(int(can_id, 16), []).append(_decode_position(data, *ranges[int(can_id, 16)]))
    return out


def _check_bus_is_safe(log, cfg):
    """Every command on the bus within the config's joint limits, and no two consecutive ones of a motor
    further apart than 1.5 times the config's speed limit over one cycle (plus an encoder step)."""
    sf, rate = cfg["safety"], cfg["service"]["rate_hz"]
    cmds = _commands(log, cfg)
    assert set(cmds) == {j["id"] for j in cfg["joints"].values()}
    for name, j in cfg["joints"].items():
        lo_deg, hi_deg = sf["hip_limits_deg"] if name.endswith("hip") else sf["knee_limits_deg"]
        ends = [j["zero_offset_rad"] + j["sign"] * j["gear_ratio"] * np.deg2rad(d) for d in (lo_deg, hi_deg)]
        lo, hi = min(ends), max(ends)
        p = np.array(cmds[j["id"]])
        quantum = (j["p_max"] - j["p_min"]) / 65535.0
        assert p.min() >= lo - quantum and p.max() <= hi + quantum, (name, p.min(), p.max(), lo, hi)
        per_cycle = sf["max_joint_speed_rad_s"] * j["gear_ratio"] / rate
        assert np.abs(np.diff(p)).max() <= 1.5 * per_cycle + quantum, (name, np.abs(np.diff(p)).max(), per_cycle)


def test_climb_completes_and_measures_the_scene(tmp_path):
    cfg, port = _config(tmp_path)
    summary, log, seen = _run(cfg, tmp_path, None, port=port)
    # Perception's own count of the steps, against the scene's truth.
    assert summary["state"] == "finished" and summary["steps_climbed"] == summary["scene"]["steps"] == 2, summary
    assert not summary["faults"]
    assert abs(summary["stairs"]["riser_height_mm"] - 150) <= 3.0
    assert abs(summary["stairs"]["tread_depth_mm"] - 280) <= 5.0
    assert summary["loop_rate_hz"] == pytest.approx(500, rel=0.01)
    assert 0 < summary["frames_measured"] <= summary["frames_offered"]
    # Each part of the way from the confirming frame to the loop is a forward step in time.
    assert summary["frame_to_plan_ms"] > 0 and all(v >= 0 for v in summary["frame_to_plan_parts_ms"].values())
    assert set(summary["planning_ms"]) == {str(k + 1) for k in range(summary["steps_climbed"])}
    # Each step's duration as planned (the gait's time-optimal timing: about 3 s a step at speed 1).
    assert all(0.5 < v["duration_s"] < 10.0 for v in summary["planned_steps"].values()), summary["planned_steps"]
    _check_bus_is_safe(log, cfg)
    assert seen and seen[-1]["state"] == "finished"


def test_stairs_whose_first_edge_is_out_of_view_are_never_climbed(tmp_path):
    # Going down, the wearer stops with the floor's edge below the image: the first tread seen looks like
    # the floor, and without the camera's height its far edge would be taken for the first one.
    cfg, port = _config(tmp_path, replace=[('direction = "ascending"', 'direction = "descending"'),
                                           ("first_step_mm = 350 ", "first_step_mm = 220 ")])
    stairs = []
    svc = ExoService(cfg)
    session = side = None

    def until_seen(svc):
        # Five staircases seen (a loaded host measures slowly), then the run ends.
        _wait_for(lambda: len([m for m in stairs if m.get("detected")]) >= 5 or svc._stop.is_set())
        time.sleep(1.0)
        svc._stop.set()

    try:
        svc.start()
        session = _watch_status(port, stairs, "stairs")
        side = _Side(until_seen, svc)
        summary = svc.run(0.0, GIVE_UP_S)
    finally:
        svc.stop()
        if session:
            session.close()
    if side is not None:
        side.check()
    assert summary["state"] == "standing" and summary["stairs"] is None and summary["steps_climbed"] == 0
    assert not summary["planning_ms"] and not summary["faults"]
    late = [m for m in stairs if m.get("detected")][-5:]
    assert late and all(m["direction"] == "descending" and m["distance_to_first_step_mm"] is None and
                        "first step is not in view" in m["reason"] for m in late), late


# For faults timed by the camera's stream: the climb at 0.6 of the limits lasts about 9 s, from about 3 s into
# the stream (at full pace, under 6 s: a fault timed for mid-climb could come after it).
MID_CLIMB_PACE = ('speed = 1.0 ', 'speed = 0.6 ')


def _fault_case(tmp_path, overrides, inject, expect, replace=()):
    cfg, port = _config(tmp_path, replace, **overrides)
    summary, log, seen = _run(cfg, tmp_path, None, inject, port)
    assert summary["state"] == "hold", summary
    assert any(expect in f["message"] for f in summary["faults"]), summary["faults"]
    _check_bus_is_safe(log, cfg)
    assert seen and any(expect in " ".join(s["faults"]) for s in seen), seen[-1:]
    return summary


def _when_climbing(svc, action, after_s=1.0):
    end = time.monotonic() + GIVE_UP_S
    while time.monotonic() < end and svc.sm.mode.value not in ("climbing", "hold") and not svc._stop.is_set():
        time.sleep(0.02)
    time.sleep(after_s)
    # A run already in hold (another fault) has no step to act on; the test's assertions say which fault.
    if svc.sm.mode.value == "climbing":
        action(svc)


def test_camera_unplugged_mid_climb(tmp_path):
    # The mock camera lives in the perception process: unplug it by configuration, after confirmation.
    _fault_case(tmp_path, {"camera": "disconnect_at_s = 6.0"}, None, "camera", [MID_CLIMB_PACE])


def test_a_stalled_camera_mid_climb_holds_on_the_camera_timeout(tmp_path):
    # The camera stops sending frames, connected and silent: only the loop's camera timeout can catch it.
    # 7 s into the camera's stream the 2-step climb has begun and is not over.
    cfg, port = _config(tmp_path, [MID_CLIMB_PACE], camera="stall_at_s = 7.0\nstall_s = 60.0")
    cfg["safety"]["camera_timeout_s"] = 0.5  # the demo's
    summary, log, seen = _run(cfg, tmp_path, None, None, port)
    fault = summary["faults"][0] if summary["faults"] else None
    assert fault and fault["kind"] == "camera" and "no camera frame for" in fault["message"], summary["faults"]
    assert fault["mode"] == "climbing", (fault, summary["transitions"])  # the stall came mid-climb
    silent_ms = float(fault["message"].split("for ")[1].split(" ms")[0])
    assert silent_ms >= cfg["safety"]["camera_timeout_s"] * 1e3, fault  # as published, to the ms
    assert summary["state"] == "hold"
    _check_bus_is_safe(log, cfg)
    assert seen and any("no camera frame" in " ".join(s["faults"]) for s in seen), seen[-1:]


def test_a_camera_silent_while_standing_is_published_and_the_climb_waits_for_it(tmp_path):
    # Stalled from 1 s to 4 s of its stream, while the wearer walks up: a fault to see, not a hold; the stairs
    # are confirmed from frames after it and climbed.
    cfg, port = _config(tmp_path, camera="stall_at_s = 1.0\nstall_s = 3.0")
    cfg["safety"]["camera_timeout_s"] = 0.5
    summary, log, seen = _run(cfg, tmp_path, None, None, port)
    (fault,) = summary["faults"]
    assert fault["kind"] == "camera" and not fault["held"] and fault["mode"] == "standing", fault
    assert "standing: no climb until frames return" in fault["message"]
    assert summary["state"] == "finished" and summary["steps_climbed"] == summary["scene"]["steps"]
    confirmed = next(t for t, _, b in summary["transitions"] if b == "stairs_confirmed")
    assert confirmed > fault["t_mono"] - 0.001, (fault, summary["transitions"])  # after the silence, not before
    assert seen and any("standing: no climb" in " ".join(s["faults"]) for s in seen)
    _check_bus_is_safe(log, cfg)


def test_can_errors_are_counted_each_over_a_second(tmp_path):
    cfg, _ = _config(tmp_path)
    assert cfg["safety"]["max_can_errors"] == 5
    svc = ExoService(cfg)
    svc._can_error(0.0, 3, "x")
    svc._can_error(0.5, 1, "x")
    svc._can_error(1.6, 1, "x")  # those at 0.0 and 0.5 are over a second old: one within the second
    assert not svc.faults
    svc._can_error(1.7, 4, "CAN error frames: 4 (bus error)")  # every frame counts, not every call
    (fault,) = svc.faults
    assert fault["kind"] == "can" and fault["held"] and fault["message"].startswith("5 CAN errors within 1 s")


def test_the_camera_silence_by_mode(tmp_path):
    from types import SimpleNamespace

    from exo_service.service.run import FIRST_FRAME_S
    from exo_service.service.statemachine import Mode

    cfg, _ = _config(tmp_path)
    cfg["safety"]["camera_timeout_s"] = 0.5
    svc = ExoService(cfg)
    svc._frames_awaited_since = 0.0
    svc._check_camera(FIRST_FRAME_S - 1)
    assert not svc.faults
    svc._check_camera(FIRST_FRAME_S + 1)  # standing, never a frame: said, not held
    assert [(f["kind"], f["held"]) for f in svc.faults] == [("camera", False)]
    assert "no camera frame in the first" in svc.faults[0]["message"]
    frame = {"kind": "measurement", "t_done": 1.0, "t_frame": 0.9, "compute_ms": 20.0, "seq": 1}
    svc.perception = SimpleNamespace(poll=lambda: [dict(frame)])
    svc._take_results(20.0)  # frames come: a later silence is reported again
    svc.perception = SimpleNamespace(poll=lambda: [])
    svc._check_camera(20.6)
    assert len(svc.faults) == 2 and "no camera frame for 600 ms (standing" in svc.faults[1]["message"]
    svc._restarting = True
    svc.last_frame_t = 0.0
    svc._check_camera(30.0)  # no frames while the workers restart
    assert len(svc.faults) == 2
    svc._restarting = False
    svc.perception = SimpleNamespace(poll=lambda: [dict(frame)])
    svc._take_results(40.0)
    svc.sm.go(Mode.CONFIRMED, "test")
    svc._check_camera(40.6)  # a climb is pending: held
    assert svc.faults[-1]["held"] and svc.sm.mode is Mode.HOLD


def test_a_warning_does_not_hide_a_hold_of_its_kind(tmp_path):
    from exo_service.service.statemachine import Mode

    cfg, _ = _config(tmp_path)
    svc = ExoService(cfg)
    svc._fault("camera", "no camera frame for 600 ms (standing: no climb until frames return)", hold=False)
    assert svc.sm.mode is Mode.STANDING and not svc.safety.holding
    svc._fault("camera", "no camera frame for 600 ms (standing: ...)", hold=False)  # once
    svc._fault("camera", "no camera frame for 700 ms")
    assert svc.sm.mode is Mode.HOLD and svc.safety.holding
    svc._fault("camera", "no camera frame for 800 ms")  # once held, once
    assert [f["held"] for f in svc.faults] == [False, True]


def test_half_the_frames_dropped_is_no_fault(tmp_path):
    # Half the frames lost: the rest still confirm the stairs, and a lost frame is no fault of itself (with
    # the camera timeout of these tests: on this shared host 0.5 s passed between measured frames with a
    # quarter of them lost).
    cfg, _ = _config(tmp_path, camera="drop_every = 2")
    summary, log, _ = _run(cfg, tmp_path, None)
    assert summary["state"] == "finished" and not summary["faults"], summary["faults"]
    assert summary["steps_climbed"] == summary["scene"]["steps"]
    # Every second frame of the camera's sequence never came: perception measured at most half.
    assert summary["frames_measured"] <= summary["frames_offered"] / 2 + 1, summary
    _check_bus_is_safe(log, cfg)


def test_imu_babbling_garbage(tmp_path):
    _fault_case(tmp_path, {}, lambda svc: _when_climbing(
        svc, lambda s: s.rig.call("imu", "start_garbage")), "imu")


def test_imu_unplugged_and_replugged_mid_climb_holds_and_is_reopened(tmp_path):
    def unplug_replug(svc):
        svc.rig.call("imu", "unplug")
        time.sleep(1.0)
        svc.rig.call("imu", "replug")

    summary = _fault_case(tmp_path, {}, lambda svc: _when_climbing(svc, unplug_replug), "imu")
    assert summary["imu_reconnects"] >= 1, summary["faults"]
    assert [f["kind"] for f in summary["faults"]] == ["imu"], summary["faults"]  # once, its cause


def test_motor_stops_replying(tmp_path):
    _fault_case(tmp_path, {}, lambda svc: _when_climbing(svc, lambda s: s.rig.call("motors", "silence", 2)), "no reply")


def test_motor_error_code(tmp_path):
    _fault_case(tmp_path, {}, lambda svc: _when_climbing(svc, lambda s: s.rig.call("motors", "fail", 3, 1)),
                "error code 1")


def test_can_bus_off_mid_climb_holds_at_once(tmp_path):
    # Our controller off the bus: no command reaches a motor. A hold, published, without waiting for the
    # motors' silence to time out (the error frame is the first sign).
    summary = _fault_case(tmp_path, {}, lambda svc: _when_climbing(svc, lambda s: s.rig.call("motors", "bus_off",
                                                                                               2.0)), "bus-off")
    fault = next(f for f in summary["faults"] if "bus-off" in f["message"])
    assert fault["kind"] == "can" and fault["held"] and fault["mode"] == "climbing", summary["faults"]
    assert summary["can_errors"] >= 1


def test_a_full_disk_for_the_can_log_is_a_fault_but_not_a_hold(tmp_path):
    # The log written to a device that is always full (writes fail with ENOSPC, as on a full disk): the
    # climb goes on, the fault says where and why, nothing is held for it.
    cfg, port = _config(tmp_path)
    (tmp_path / "can.log").symlink_to("/dev/full")
    summary, _, seen = _run(cfg, tmp_path, None, None, port)
    assert summary["state"] == "finished" and summary["steps_climbed"] == summary["scene"]["steps"], summary
    (fault,) = summary["faults"]
    assert fault["kind"] == "can-log" and not fault["held"], fault
    assert "No space left on device" in fault["message"] and "can.log" in fault["message"]
    assert summary["can_log"]["error"] == fault["message"] and summary["can_log"]["frames_dropped"] > 0
    assert seen and any("No space left" in " ".join(s["faults"]) for s in seen)


def test_a_non_finite_setpoint_is_held_and_reported(tmp_path):
    # A plan gone bad (here, overwritten in its shared memory): the safety layer holds, the service faults.
    _fault_case(tmp_path, {}, lambda svc: _when_climbing(svc, lambda s: s.current.q.__setitem__(
        slice(None), np.nan)), "non-finite setpoint")


def test_a_stalled_loop_is_caught_by_the_watchdog(tmp_path):
    # The loop blocks in a motor read for twice the watchdog's limit: the watchdog thread holds the posture.
    def stall(svc):
        read = svc.motors.read

        def slow_read():
            svc.motors.read = read
            time.sleep(2 * STALL_PROOF_S)
            return read()

        svc.motors.read = slow_read

    summary = _fault_case(tmp_path, {}, lambda svc: _when_climbing(svc, stall),
                          f"control loop silent for over {STALL_PROOF_S * 1e3:.0f} ms")
    assert summary["faults"][0]["kind"] == "watchdog", summary["faults"]


def test_bad_config_fails_fast(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((REPO / "config" / "mock.toml").read_text().replace("rate_hz = 500", "rate_hz = \"fast\""))
    with pytest.raises(ConfigError, match="bad.toml: service.rate_hz: expected"):
        load_config(bad)
    bad.write_text("[service]\nid = 'x'\n[motors.joints.left_hip]\nid = 1\n")
    with pytest.raises(ConfigError, match="motors.joints.left_knee: missing"):
        load_config(bad)
    bad.write_text("[servce]\n")
    with pytest.raises(ConfigError, match="servce: unknown section"):
        load_config(bad)
    mock = (REPO / "config" / "mock.toml").read_text()
    bad.write_text(mock.replace("mount_height_mm = 1100", "mount_height_mm = -1"))
    with pytest.raises(ConfigError, match="camera.mount_height_mm: must be 0"):
        load_config(bad)
    bad.write_text(mock.replace("rise_mm = 150\n", "rise_mm = 150\nrises_mm = [150]\n"))
    with pytest.raises(ConfigError, match=r"scene.rises_mm: must be 2 positive rises \(scene.steps\)"):
        load_config(bad)
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "nope.toml")


@pytest.mark.parametrize("name", ["mock.toml", "exoskeleton.toml"])
def test_the_shipped_configs_validate(name):
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("the configs pin the loop and the helpers to CPUs 0 and 1")
    cfg = load_config(REPO / "config" / name)
    assert cfg["camera"]["mount_height_mm"] > 0  # the first step is checked against the floor
    assert cfg["telemetry"]["listen"] == ["tcp/127.0.0.1:7447"] and not cfg["telemetry"]["commands"]


def test_cli_rejects_a_bad_config(tmp_path, capsys):
    from exo_service.cli.service import main

    bad = tmp_path / "bad.toml"
    bad.write_text("[imu]\nprot = 1\n")
    assert main(["run", "--config", str(bad)]) == 2
    assert "imu.prot: unknown key" in capsys.readouterr().err


def test_cli_refuses_an_output_it_could_not_write_before_running(tmp_path, capsys):
    from exo_service.cli.service import main

    t0 = time.monotonic()
    missing = tmp_path / "no-such-dir" / "summary.json"
    assert main(["run", "--config", str(REPO / "config" / "mock.toml"), "--summary-json", str(missing)]) == 2
    assert f"--summary-json {missing}: cannot write in" in capsys.readouterr().err
    assert time.monotonic() - t0 < 5  # no service was started


def _frame(rise, run, direction="ascending", distance=350.0, first_rise="same", confidence=0.8, withheld=(),
           split=0):
    first = rise if first_rise == "same" else first_rise
    return {"detected": True, "direction": direction, "riser_height_mm": rise, "tread_depth_mm": run,
            "steps": [{"rise_mm": first, "run_mm": run}], "distance_to_first_step_mm": distance,
            "confidence": confidence, "withheld": list(withheld), "split": split}


def test_fusion_never_confirms_an_unsure_or_disagreeing_staircase():
    from exo_service.service.perception_worker import fuse

    assert fuse([_frame(150, 280)] * 3, 3, 8.0, 0.25) is not None
    assert fuse([_frame(150, 280), _frame(150, 280, confidence=0.2), _frame(150, 280)], 3, 8.0, 0.25) is None
    assert fuse([_frame(150, 280)] * 2 + [_frame(150, 280, withheld=["step 2: rise 180 mm disagrees"])],
                3, 8.0, 0.25) is None
    assert fuse([_frame(150, 280), _frame(150, 280, split=2), _frame(150, 280)], 3, 8.0, 0.0) is None
    assert fuse([_frame(150, 280), _frame(150, 280, confidence=float("nan")), _frame(150, 280)], 3, 8.0, 0.1) is None


def test_fusion_confirms_only_what_every_frame_agrees_on():
    from exo_service.service.perception_worker import fuse

    agreed = fuse([_frame(150, 280), _frame(152, 281), _frame(151, 279)], 3, 8.0)
    assert agreed["riser_height_mm"] == 151 and agreed["tread_depth_mm"] == 280
    assert fuse([_frame(150, None)] * 3, 3, 8.0)["tread_depth_mm"] is None  # never measured: None, not a guess
    # A tread measured in some frames only is not agreed on: a 200 mm tread once seen as 300 mm must not
    # pass as their median, 250 mm.
    assert fuse([_frame(150, None), _frame(150, 300), _frame(150, 200)], 3, 8.0) is None
    assert fuse([_frame(150, 280), _frame(150, None), _frame(150, 281)], 3, 8.0) is None
    assert fuse([_frame(150, 280), _frame(150, 300), _frame(151, 280)], 3, 8.0) is None
    assert fuse([_frame(150, 280), _frame(170, 280), _frame(151, 280)], 3, 8.0) is None
    assert fuse([_frame(150, 280), _frame(150, 280, "descending"), _frame(150, 280)], 3, 8.0) is None
    assert fuse([_frame(150, 280)] * 2, 3, 8.0) is None
    # Step 1 starts at the distance and takes the first step's rise: a wearer still walking up to the stairs
    # (27 mm a frame) or a first rise seen differently is not agreed on.
    assert fuse([_frame(150, 280, distance=d) for d in (404, 377, 350)], 3, 8.0) is None
    assert fuse([_frame(150, 280, distance=d) for d in (352, 350, 351)], 3, 8.0)["distance_to_first_step_mm"] == 351
    assert fuse([_frame(150, 280, first_rise=r) for r in (150, 165, 150)], 3, 8.0) is None
    assert fuse([_frame(150, 280, first_rise=r) for r in (150, None, 150)], 3, 8.0) is None


def test_fusion_keeps_each_step_every_frame_agrees_on():
    from exo_service.service.perception_worker import fuse

    def frame(*steps):
        return dict(_frame(160, 280), steps=[{"rise_mm": r, "run_mm": w} for r, w in steps])

    agreed = fuse([frame((150, 280), (175, 281), (170, None)), frame((151, 279), (174, 282)),
                   frame((150, 280), (190, 280), (171, None))], 3, 8.0)
    # The steps all saw, each value their median where agreed: the second rise was seen as 190 once.
    assert agreed["steps"] == [{"rise_mm": 150, "run_mm": 280}, {"rise_mm": None, "run_mm": 281}]


def test_later_steps_take_their_own_rise_as_seen_before_the_climb(tmp_path):
    from exo_service.service.planner_worker import gait_params, plan_step

    params = gait_params(load_config(REPO / "config" / "mock.toml"))
    origin = {"riser_height_mm": 162.0, "tread_depth_mm": 280.0, "direction": "ascending",
              "distance_to_first_step_mm": 350.0, "steps": [{"rise_mm": 150.0, "run_mm": 280.0},
                                                            {"rise_mm": 175.0, "run_mm": None}]}
    newer = dict(origin, riser_height_mm=160.0, tread_depth_mm=276.0, steps=[{"rise_mm": 170.0, "run_mm": None}])
    assert plan_step(1, 3, origin, params).spec.rises_m[0] == pytest.approx(0.150)
    two = plan_step(2, 3, newer, params, origin)
    assert two.spec.rises_m[0] == pytest.approx(0.175)  # its own, not newer's first entry (which riser?)
    assert two.spec.runs_m[0] == pytest.approx(0.276)  # the newest median
    # Beyond what the climb's first measurement saw: the newest median.
    assert plan_step(3, 3, newer, params, origin).spec.rises_m[0] == pytest.approx(0.160)


def test_an_uneven_staircase_is_climbed_step_by_step(tmp_path):
    # 10 mm apart, as building codes allow at most; steps further apart are withheld and never confirmed.
    cfg, _ = _config(tmp_path, replace=[("rise_mm = 150\n", "rise_mm = 150\nrises_mm = [150, 160]\n")])
    summary, log, _ = _run(cfg, tmp_path, None)
    assert summary["state"] == "finished" and summary["steps_climbed"] == 2, summary["faults"]
    planned = summary["planned_steps"]
    assert abs(planned["1"]["rise_mm"] - 150) <= 3.0 and abs(planned["2"]["rise_mm"] - 160) <= 3.0, planned
    _check_bus_is_safe(log, cfg)


def test_frame_to_plan_ends_when_the_loop_holds_both_plan_and_confirmation():
    from exo_service.service.run import frame_to_plan

    confirmed = {"t_frame": 10.000, "t_done": 10.025}
    plan = {"t_requested": 10.026, "t_started": 10.027, "t_done": 10.035}
    # The plan first (its process's queue was quicker than perception's): counted to the confirmation.
    total, parts = frame_to_plan(plan, 10.036, confirmed, 10.040)
    assert total == pytest.approx(40.0) and sum(parts.values()) == pytest.approx(total)
    assert parts["delivered"] == pytest.approx(5.0) and parts["planned"] == pytest.approx(8.0)
    total, parts = frame_to_plan(plan, 10.037, confirmed, 10.030)
    assert total == pytest.approx(37.0) and parts["delivered"] == pytest.approx(2.0)


def test_perception_warm_up_runs_the_whole_pipeline():
    # It warms what a staircase exercises (planes, corners, the stairs model) only if it finds one.
    from exo_service.service.perception_worker import warm_up

    runs = warm_up()
    assert len(runs) == 3 and all(m.model.detected and m.model.direction == "ascending" for m in runs)
    assert all(m.l0_solves > 0 and m.model.run_m is not None for m in runs)


def _send_command(port, text):
    import zenoh

    from exo_service.service.telemetry import zenoh_config

    session = zenoh.open(zenoh_config("peer", [], [f"tcp/127.0.0.1:{port}"]))
    try:
        time.sleep(0.5)  # the peers find each other
        session.put("exo/exo1/command", text)
        time.sleep(0.5)
    finally:
        session.close()


def test_climb_waits_for_a_command_when_configured(tmp_path):
    cfg, port = _config(tmp_path, telemetry="commands = true")
    cfg["service"]["step_trigger"] = "command"
    seen = {}

    def command(svc):
        end = time.monotonic() + GIVE_UP_S
        while time.monotonic() < end and not svc.step_plans and not svc._stop.is_set():
            time.sleep(0.05)
        time.sleep(1.0)
        seen["before"] = svc.sm.mode.value  # planned, but waiting for the command
        _send_command(port, "climb")

    summary, _, _ = _run(cfg, tmp_path, None, command)
    assert seen["before"] == "stairs_confirmed", seen
    climbed_at = [t for t, a, b in summary["transitions"] if b == "climbing"]
    confirmed_at = [t for t, a, b in summary["transitions"] if b == "stairs_confirmed"]
    assert climbed_at and confirmed_at and climbed_at[0] - confirmed_at[0] > 1.0, summary["transitions"]
    assert summary["state"] == "finished" and summary["faults"] == [], summary["faults"]


def test_command_trigger_needs_commands_enabled(tmp_path):
    bad = tmp_path / "c.toml"
    bad.write_text((REPO / "config" / "mock.toml").read_text().replace('step_trigger = "auto"',
                                                                       'step_trigger = "command"'))
    with pytest.raises(ConfigError, match="step_trigger: command needs"):
        load_config(bad)


def test_step_plans_join_and_later_steps_follow_the_newest_measurement(tmp_path):
    from exo_service.service.planner_worker import gait_params, plan_step

    cfg, _ = _config(tmp_path)
    params = gait_params(cfg)
    first = {"riser_height_mm": 150.0, "tread_depth_mm": 280.0, "direction": "ascending",
             "distance_to_first_step_mm": 350.0, "steps": [{"rise_mm": 152.0, "run_mm": 281.0}]}
    one = plan_step(1, 2, first, params)
    assert one.spec.rises_m[0] == pytest.approx(0.152)
    newer = dict(first, riser_height_mm=148.0, tread_depth_mm=276.0)
    two = plan_step(2, 2, newer, params)
    assert two.spec.rises_m[0] == pytest.approx(0.148)
    # Both end standing, feet together and legs straight: step 2 starts where step 1 stops, at rest.
    assert np.allclose(one.q[-1], two.q[0], atol=1e-6)
    assert np.allclose(one.qd[-1], 0.0, atol=1e-3) and np.allclose(two.qd[0], 0.0, atol=1e-3)


def test_a_climb_of_several_steps_is_never_planned_on_a_guessed_run():
    from exo_service.gait.kinematics import GaitError
    from exo_service.service.planner_worker import gait_params, plan_step

    params = gait_params(load_config(REPO / "config" / "mock.toml"))
    unmeasured = {"riser_height_mm": 150.0, "tread_depth_mm": None, "steps": [{"rise_mm": 150.0, "run_mm": None}],
                  "distance_to_first_step_mm": 350.0, "direction": "ascending"}
    with pytest.raises(GaitError, match="tread depth was not measured"):
        plan_step(1, 2, unmeasured, params)
    assert plan_step(1, 1, unmeasured, params).duration > 0  # one step onto a landing needs no run


def test_keep_awake_needs_a_loop_cpu(tmp_path):
    bad = tmp_path / "bad.toml"
    text = (REPO / "config" / "mock.toml").read_text().replace("loop_cpu = 1", "loop_cpu = -1")
    bad.write_text(text.replace("[service]\n", "[service]\nkeep_cpu_awake = true\n", 1).replace(
        "keep_cpu_awake = false\n", ""))
    with pytest.raises(ConfigError, match="service.keep_cpu_awake: needs service.loop_cpu"):
        load_config(bad)



def test_a_priority_sched_fifo_has_not_is_a_config_error(tmp_path):
    bad = tmp_path / "bad.toml"
    text = (REPO / "config" / "mock.toml").read_text()
    bad.write_text(text.replace("[service]\n", "[service]\nrt_priority = 120\n", 1))
    with pytest.raises(ConfigError, match="bad.toml: service.rt_priority: must be a SCHED_FIFO priority, 1..99"):
        load_config(bad)

def test_a_cpu_this_process_cannot_use_is_a_config_error(tmp_path):
    bad = tmp_path / "bad.toml"
    beyond = max(os.sched_getaffinity(0)) + 1
    bad.write_text((REPO / "config" / "mock.toml").read_text().replace("planner_cpu = 0", f"planner_cpu = {beyond}"))
    with pytest.raises(ConfigError, match=f"bad.toml: service.planner_cpu: CPU {beyond} is not one"):
        load_config(bad)


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="needs 2 CPUs")
def test_helper_threads_share_the_loop_cpu_and_helper_processes_keep_theirs(tmp_path):
    cfg, _ = _config(tmp_path)
    before = os.sched_getaffinity(0)
    svc = ExoService(cfg)
    try:
        svc.start()
        assert os.sched_getaffinity(0) == before  # the calling thread is left alone
        helpers = [t for t in threading.enumerate() if t.name in ("telemetry", "imu-reader")]
        assert len(helpers) == 2, threading.enumerate()
        for t in helpers:
            assert os.sched_getaffinity(t.native_id) == {cfg["service"]["loop_cpu"]}, t.name
            assert os.sched_getscheduler(t.native_id) & ~os.SCHED_RESET_ON_FORK == os.SCHED_OTHER  # realtime off
        # The children settle their CPUs once their interpreters are up.
        for proc, key in ((svc.perception.proc, "perception_cpu"), (svc.perception.planner, "planner_cpu")):
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and os.sched_getaffinity(proc.pid) != {cfg["service"][key]}:
                time.sleep(0.05)
            assert os.sched_getaffinity(proc.pid) == {cfg["service"][key]}, key
    finally:
        svc.stop()


@pytest.mark.skipif((os.cpu_count() or 1) < 2 or os.geteuid() != 0, reason="needs 2 CPUs and SCHED_FIFO (root)")
def test_with_realtime_the_helper_threads_run_fifo_below_the_loop(tmp_path):
    cfg, _ = _config(tmp_path)
    cfg["service"]["realtime"] = True
    svc = ExoService(cfg)
    try:
        svc.start()
        assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the calling thread is left alone
        helpers = [t for t in threading.enumerate() if t.name in ("telemetry", "imu-reader")]
        assert len(helpers) == 2, threading.enumerate()
        for t in helpers:
            assert os.sched_getscheduler(t.native_id) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO, t.name
            assert os.sched_getparam(t.native_id).sched_priority == cfg["service"]["rt_priority"] - 10
        assert os.sched_getscheduler(svc.perception.proc.pid) == os.SCHED_OTHER
        # The planner, once warmed up: at the lowest SCHED_FIFO priority, above the mock devices on its CPU.
        end = time.monotonic() + 10
        while time.monotonic() < end and os.sched_getscheduler(svc.perception.planner.pid) == os.SCHED_OTHER:
            time.sleep(0.05)
        assert os.sched_getscheduler(svc.perception.planner.pid) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
        assert os.sched_getparam(svc.perception.planner.pid).sched_priority == 1
        assert os.sched_getaffinity(svc.perception.planner.pid) == {cfg["service"]["planner_cpu"]}
        # The loop's watchdog too, which lives as long as a run: left SCHED_OTHER on any CPU, it could be
        # preempted holding the interpreter the loop needs.
        seen = {}

        def look():
            time.sleep(0.5)
            for t in threading.enumerate():
                if t.name == "loop-watchdog":
                    seen.update(cpus=os.sched_getaffinity(t.native_id), policy=os.sched_getscheduler(t.native_id),
                                priority=os.sched_getparam(t.native_id).sched_priority)

        looker = threading.Thread(target=look)
        looker.start()
        svc.run(1.0)
        looker.join()
        assert seen, "no loop-watchdog thread while the loop ran"
        assert seen["cpus"] == {cfg["service"]["loop_cpu"]}
        assert seen["policy"] & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
        assert seen["priority"] == cfg["service"]["rt_priority"] - 10
    finally:
        svc.stop()



def test_a_staircase_the_gait_refuses_is_a_fault_not_a_climb(tmp_path):
    # Treads of 220 mm leave no room for the 180 mm foot and its margins (240 mm): the planner refuses step 1.
    # (At 200 mm a measured 199.9 met the 200 mm floor on runs first, and 200.0 once planned: see test_gait.)
    cfg, port = _config(tmp_path)
    cfg["scene"]["run_mm"] = 220
    summary, log, seen = _run(cfg, tmp_path, None, None, port)
    # What was measured and when, for a failure to say which frames the refusal came from.
    said = (summary["faults"], summary["stairs"], summary["transitions"])
    assert summary["state"] == "hold" and summary["steps_climbed"] == 0, said
    assert any(f["kind"] == "gait" and "step 1 refused" in f["message"] and "too short" in f["message"]
               for f in summary["faults"]), said
    assert not any(b == "climbing" for _, a, b in summary["transitions"]), summary["transitions"]
    assert seen and any("refused" in " ".join(s["faults"]) for s in seen), seen[-1:]
    _check_bus_is_safe(log, cfg)


def test_the_steps_to_climb_are_perceptions_count_on_the_mock_camera_too():
    from exo_service.service.perception_worker import step_count

    cfg = load_config(REPO / "config" / "mock.toml")
    cfg["scene"]["steps"] = 5  # the truth, which the service must not be fed
    seen = {"steps": [{"rise_mm": 150.0, "run_mm": 280.0}] * 3}
    assert step_count(seen, cfg) == 3
    assert step_count({"steps": []}, cfg) == 1  # a landing seen, no riser beyond: one step


def test_the_cli_run_prints_its_summary_with_the_step_durations(tmp_path, capsys):
    from exo_service.cli.service import main

    cfg_path = tmp_path / "exo.toml"
    text = (REPO / "config" / "mock.toml").read_text()
    text = text.replace('listen = ["tcp/127.0.0.1:7447"]', f'listen = ["tcp/127.0.0.1:{_free_port()}"]')
    text = text.replace('channel = "/tmp/exo-stairs-mock-can"', f'channel = "{tmp_path / "can"}"')
    for old, new in (("motor_timeout_s = 0.05 ", f"motor_timeout_s = {STALL_PROOF_S} "),
                     ("watchdog_s = 0.05\n", f"watchdog_s = {STALL_PROOF_S}\n"),
                     ("imu_timeout_s = 0.25 ", f"imu_timeout_s = {STALL_PROOF_S} "),
                     ("camera_timeout_s = 0.5\n", f"camera_timeout_s = {CAMERA_STALL_PROOF_S}\n")):
        assert old in text, old
        text = text.replace(old, new)
    cfg_path.write_text(text)
    summary_path = tmp_path / "summary.json"
    rc = main(["run", "--config", str(cfg_path), "--summary-json", str(summary_path)])  # until the climb is done
    brief = json.loads(capsys.readouterr().out)
    summary = json.loads(summary_path.read_text())
    assert rc == 0 and summary["state"] == "finished", (rc, summary["faults"])
    assert len(brief["step_durations_s"]) == 2 and all(0.5 < v < 10.0 for v in brief["step_durations_s"].values())
