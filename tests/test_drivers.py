"""Drivers: protocols at their limits, real adapters against byte-exact mocks, faults as status."""

import json
import subprocess
import sys
import time

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.camera.depthai_camera import DEPTHAI_ENV, DepthaiCamera
from drivers.camera.mock import MockCamera
from drivers.config import ConfigError, joint, section
from drivers.imu.mock import MockImuWriter
from drivers.imu.serial_imu import WitMotionImu
from drivers.imu.witmotion import ACCEL, ANGLE, GYRO, StreamParser, decode, encode
from drivers.lifecycle import DriverError, LifecycleError, State
from drivers.motors import canerr
from drivers.motors.can_motors import CanMotors, JointMotor
from drivers.motors.mit import Ranges, decode_command, decode_reply, encode_command, encode_reply, float_to_uint
from drivers.motors.mock import MockMotor, MockMotorBus
from drivers.motors.unixcan import pack_frame, unpack_frame
from drivers.walk import ScriptedWalk
from exo_service.perception.pipeline import measure_depth
from exo_service.perception.synthetic import Scene
from tests.waiting import wait_for

R = Ranges()


def _wait(cond, timeout=2.0):
    return wait_for(cond, timeout)


# --- MIT protocol ------------------------------------------------------------------------------------


@pytest.mark.parametrize("p, v, kp, kd, t", [
    (0.0, 0.0, 0.0, 0.0, 0.0), (R.p_min, R.v_min, 0.0, 0.0, R.t_min), (R.p_max, R.v_max, R.kp_max, R.kd_max, R.t_max),
    (3.21, -7.5, 120.0, 1.3, 4.4),
])
def test_command_round_trip_within_one_step(p, v, kp, kd, t):
    got = decode_command(encode_command(p, v, kp, kd, t))
    steps = [(R.p_max - R.p_min) / 65535, (R.v_max - R.v_min) / 4095, R.kp_max / 4095, R.kd_max / 4095,
             (R.t_max - R.t_min) / 4095]
    for want, have, step in zip((p, v, kp, kd, t), got, steps):
        assert abs(want - have) <= step + 1e-12


def test_out_of_range_is_clamped_never_wrapped():
    hi = decode_command(encode_command(99.0, 999.0, 1e4, 50.0, 100.0))
    lo = decode_command(encode_command(-99.0, -999.0, -5.0, -1.0, -100.0))
    # The position stops one code short of its maximum: see mit.P_CODE_MAX.
    assert np.allclose(hi, (R.p_max, R.v_max, R.kp_max, R.kd_max, R.t_max), atol=(R.p_max - R.p_min) / 65535)
    assert np.allclose(lo, (R.p_min, R.v_min, 0.0, 0.0, R.t_min))
    assert float_to_uint(1e9, 0, 1, 12) == 4095 and float_to_uint(-1e9, 0, 1, 12) == 0


def test_byte_layout_matches_the_protocol():
    data = encode_command(R.p_max, R.v_min, R.kp_max, 0.0, R.t_max)
    assert data == bytes([0xFF, 0xFE, 0x00, 0x0F, 0xFF, 0x00, 0x0F, 0xFF])
    reply = decode_reply(encode_reply(5, 1.0, -2.0, 3.0, 40, 2))
    assert reply.motor_id == 5 and reply.temperature_c == 40 and reply.error == "over-current"
    assert abs(reply.position - 1.0) < 4e-4 and abs(reply.velocity + 2.0) < 0.03 and abs(reply.torque - 3.0) < 0.01


def test_joint_mapping_round_trip():
    j = JointMotor("left_knee", 3, gear_ratio=2.0, sign=-1, zero_offset_rad=0.5)
    for q in (-0.3, 0.0, 1.7):
        assert np.isclose(j.to_joint(j.to_motor(q)), q)
    lo, hi = j.joint_range()
    assert np.isclose(j.to_motor(lo), R.p_max) and np.isclose(j.to_motor(hi), R.p_min)


# --- IMU --------------------------------------------------------------------------------------------


def _groups(n, rng):
    """n groups of acceleration, rate and angle frames, back to back as the sensor sends them."""
    return [encode(ACCEL, list(rng.uniform(-20, 20, 3))) + encode(GYRO, list(rng.uniform(-5, 5, 3)))
            + encode(ANGLE, list(rng.uniform(-3.0, 3.0, 3))) for _ in range(n)]


@settings(max_examples=150, deadline=None)
@given(st.lists(st.binary(max_size=40), min_size=1, max_size=12), st.integers(1, 7), st.integers(0, 2**32 - 1))
def test_parser_resynchronises_after_garbage(garbage, chunk, seed):
    # The garbage keeps its 0x55 bytes: false headers, some straddling into the real frames.
    groups = _groups(len(garbage), np.random.default_rng(seed))
    stream = b"".join(g + f for g, f in zip(garbage, groups))
    parser = StreamParser()
    out = []
    for i in range(0, len(stream), chunk):
        out += parser.feed(stream[i:i + chunk])
    frames = [grp[k:k + 11] for grp in groups for k in (0, 11, 22)]
    assert len(out) == len(frames)
    for (kind, values), frame in zip(out, frames):
        # Each frame taken whole, in order (decoding itself is checked against hand-made frames elsewhere).
        assert kind == frame[1] and np.array_equal(values, decode(frame)[1])
    assert parser.counts["skipped_bytes"] == sum(len(g) for g in garbage)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=300))
def test_parser_never_fails_on_noise(noise):
    parser = StreamParser()
    frames = parser.feed(noise)
    assert parser.counts["frames"] == len(frames)


def test_bad_checksum_is_skipped_and_counted():
    good = encode(ANGLE, [0.1, 0.2, 0.3])
    bad = bytearray(good)
    bad[10] ^= 0xFF
    parser = StreamParser()
    out = parser.feed(bytes(bad) + good + good)
    assert len(out) == 2 and parser.counts["bad_checksum"] == 1


def test_real_adapter_reads_the_mock_through_a_pty():
    walk = ScriptedWalk(pitch_deg=33.0, start_gap_m=0.0, bob_deg=0.0)
    writer = MockImuWriter(walk, rate_hz=200, garbage_every=5, bit_error_rate=0.002, seed=3).start()
    imu = WitMotionImu(writer.port, stale_after_s=0.1)
    try:
        imu.configure()
        imu.activate()
        # The reader may start mid-group: the first sample's acceleration can be not yet measured (NaN).
        assert _wait(lambda: imu.read()[0].ok and np.all(np.isfinite(imu.read()[1].accel_mps2)))
        status, sample = imu.read()
        assert abs(np.degrees(imu.camera_pitch_down_rad(sample)) - 33.0) < 0.05
        assert np.linalg.norm(sample.accel_mps2) == pytest.approx(9.81, abs=0.05)
        assert _wait(lambda: imu.error_counts["skipped_bytes"] > 0 or imu.error_counts["bad_checksum"] > 0)
        # Unplugged: the status says so, and the age of the last sample grows.
        writer.unplug()
        assert _wait(lambda: not imu.read()[0].ok, 1.0)
        assert "imu" in imu.read()[0].message
        # Plugged in again at the same path: reopened from its error state, samples flow again.
        assert _wait(lambda: imu.state is State.ERROR, 1.0)
        with pytest.raises(DriverError, match="cannot open"):
            imu.configure()  # nothing at the path yet
        writer.replug()
        imu.configure()
        imu.activate()
        assert _wait(lambda: imu.read()[0].ok)
    finally:
        imu.close()
        writer.stop()


def test_imu_read_never_blocks_and_reports_staleness():
    imu = WitMotionImu("loop://", stale_after_s=0.05, setup=False)
    imu.configure()
    try:
        t0 = time.perf_counter()
        status, sample = imu.read()
        assert time.perf_counter() - t0 < 0.005 and not status.ok and sample is None
        imu._serial.write(encode(ACCEL, [0, 0, 9.8]) + encode(GYRO, [0, 0, 0]) + encode(ANGLE, [0, -0.5, 0]))
        assert _wait(lambda: imu.read()[0].ok)
        time.sleep(0.08)
        status, sample = imu.read()
        assert not status.ok and "old" in status.message and sample is not None
    finally:
        imu.close()


def test_imu_bad_port_is_a_clear_error():
    with pytest.raises(DriverError, match="cannot open /dev/does-not-exist"):
        WitMotionImu("/dev/does-not-exist").configure()


# --- CAN motors ------------------------------------------------------------------------------------

JOINTS = [JointMotor("left_hip", 1), JointMotor("left_knee", 2, sign=-1), JointMotor("right_hip", 3),
          JointMotor("right_knee", 4, gear_ratio=1.5, zero_offset_rad=0.2)]


@pytest.fixture
def motors(tmp_path, request):
    channel = f"test-{request.node.name}"
    sim = MockMotorBus([MockMotor(j.motor_id, position=j.to_motor(0.0)) for j in JOINTS], channel=channel).start()
    m = CanMotors(JOINTS, interface="virtual", channel=channel, log_path=str(tmp_path / "can.log"))
    m.configure()
    m.activate()
    yield m, sim, tmp_path / "can.log"
    m.close()
    sim.stop()


def _command(target):
    return {j.name: (target, 0.0, 40.0, 1.5, 0.0) for j in JOINTS}


def test_motors_follow_commands(motors):
    m, sim, _ = motors
    for _ in range(400):
        m.write(_command(0.3))
        time.sleep(0.002)
        status, states = m.read()
    assert status.ok, status.message
    for j in JOINTS:
        assert abs(states[j.name].position_rad - 0.3) < 0.02, j.name
    assert all(mot.enabled for mot in sim.motors.values())


def test_write_before_activate_is_refused():
    m = CanMotors(JOINTS, interface="virtual", channel="test-lifecycle")
    m.configure()
    with pytest.raises(LifecycleError):
        m.write(_command(0.0))
    m.close()


def test_no_reply_is_reported_by_joint(motors):
    m, sim, _ = motors
    sim.silence(2)
    m.write(_command(0.0))
    time.sleep(0.02)
    m.read()
    m.write(_command(0.0))
    time.sleep(0.02)
    status, _ = m.read()
    assert not status.ok and "left_knee: no reply" in status.message
    assert m.health.errors.get("missing_left_knee", 0) >= 1


def test_error_code_is_reported(motors):
    m, sim, _ = motors
    sim.fail(3, 1)
    assert _wait(lambda: (m.write(_command(0.0)), not m.read()[0].ok)[1])
    status, states = m.read()
    assert "right_hip: error code 1" in status.message and states["right_hip"].error_code == 1


def test_bus_error_frame_is_counted(motors):
    m, sim, _ = motors
    sim.bus_error()
    assert _wait(lambda: "CAN error frame: 1 (protocol violation; bus error)" in m.read()[0].message)
    assert m.health.errors["error_frame"] >= 1 and m.error_frames == 1 and not m.bus_off


def test_error_frames_say_what_the_controller_reported():
    # Class bits and controller state as linux/can/error.h lays them out (CAN_ERR_CRTL = 0x4,
    # CAN_ERR_CRTL_TX_PASSIVE = 0x20 in data[1], CAN_ERR_BUSOFF = 0x40, CAN_ERR_ACK = 0x20).
    frame = lambda cid, d1=0: can.Message(arbitration_id=cid, is_error_frame=True, is_extended_id=False,  # noqa: E731
                                          data=bytes([0, d1, 0, 0, 0, 0, 0, 0]))
    assert canerr.describe(frame(0x40)) == "bus-off" and canerr.is_bus_off(frame(0x40))
    assert canerr.describe(frame(0x04, 0x20)) == "controller: transmit error-passive"
    assert canerr.describe(frame(0x20)) == "no acknowledgement" and not canerr.is_bus_off(frame(0x20))
    assert canerr.describe(frame(0x0)) == "unclassified"
    assert canerr.describe(can.Message(arbitration_id=0x04, is_error_frame=True, data=b"")) == "controller: problem"
    assert canerr.describe(frame(0x04, 0x40)) == "controller: back to error-active"
    # What counts against max_can_errors: errors of the bus, not a lost arbitration, a restart or a recovery.
    assert [canerr.counts_as_error(f) for f in (frame(0x02), frame(0x100), frame(0x04, 0x40), frame(0x88),
                                                frame(0x04, 0x20), frame(0x40), frame(0x0))] == \
        [False, False, False, True, True, True, True]
    assert canerr.is_recovery(frame(0x100)) and canerr.is_recovery(frame(0x04, 0x40))
    assert not canerr.is_recovery(frame(0x04, 0x20))
    # Through the SocketCAN frame layout the mocks speak: the class bits survive as the id.
    assert canerr.is_bus_off(unpack_frame(pack_frame(canerr.error_frame(canerr.BUSOFF)), "x"))


def test_bus_off_is_reported_until_the_controller_is_back(motors):
    m, sim, _ = motors
    sim.bus_off(0.3)
    assert _wait(lambda: (m.write(_command(0.0)), "CAN bus-off" in m.read()[0].message)[1])
    assert m.bus_off
    # Restarted (its error frame, then replies again): no longer off.
    assert _wait(lambda: (m.write(_command(0.0)), m.read()[0].ok)[1], timeout=3.0)
    assert not m.bus_off


def test_a_reply_read_with_the_bus_off_frame_does_not_clear_it():
    # Frames already queued when the controller went off the bus come in the same read: only a later
    # reply, or the controller's restart, says it is back.
    channel = "test-bus-off-order"
    m = CanMotors(JOINTS, interface="virtual", channel=channel)
    node = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    j = JOINTS[0]
    reply = can.Message(arbitration_id=0, is_extended_id=False, data=encode_reply(j.motor_id, 0.0, 0.0, 0.0, 30, 0,
                                                                                  j.ranges))
    try:
        m.configure()
        m.activate()
        node.send(canerr.error_frame(canerr.BUSOFF))
        node.send(reply)
        assert _wait(lambda: m.read() and m.bus_off, 1.0)
        status, _ = m.read()
        assert m.bus_off and "CAN bus-off" in status.message
        node.send(reply)  # a reply in a later read: back on the bus
        assert _wait(lambda: (m.read(), not m.bus_off)[1], 1.0)
    finally:
        m.close()
        node.shutdown()


def test_a_failed_write_ends_the_can_log_and_says_why(tmp_path):
    # /dev/full answers every write with ENOSPC, as a full disk does.
    channel = "test-log-full"
    sim = MockMotorBus([MockMotor(j.motor_id, position=j.to_motor(0.0)) for j in JOINTS], channel=channel).start()
    m = CanMotors(JOINTS, interface="virtual", channel=channel, log_path=str(tmp_path / "can.log"))
    try:
        m.configure()
        m.activate()
        full = open("/dev/full", "w")  # noqa: SIM115 - closed by the logger's stop
        m._logger._writer.file = full
        for _ in range(400):  # past the file's buffer: the write reaches the device
            m.write(_command(0.0))
            m.read()
        assert _wait(lambda: m.log_error is not None)
        assert "No space left on device" in m.log_error and str(tmp_path / "can.log") in m.log_error
        assert m.log_summary()["frames_dropped"] > 0
        assert m.write(_command(0.0)).ok  # the motors are still commanded
    finally:
        m.close()
        sim.stop()


def test_can_log_has_both_directions(motors):
    m, _, log = motors
    for _ in range(5):
        m.write(_command(0.1))
        time.sleep(0.005)
        m.read()
    m.close()
    lines = log.read_text().splitlines()
    assert any(line.endswith(" T") and "#FFFFFFFFFFFFFFFC" in line for line in lines)  # enter motor mode
    assert any(line.endswith(" R") for line in lines) and any(line.endswith(" T") for line in lines)


# --- camera -----------------------------------------------------------------------------------------


def test_mock_camera_frames_measure_the_scene():
    scene = Scene(rise_m=0.16, run_m=0.29)
    cam = MockCamera(scene, ScriptedWalk(pitch_deg=42.0, rise_m=0.16, run_m=0.29, start_gap_m=0.0, bob_deg=0.0),
                     fps=10)
    cam.configure()
    cam.activate()
    try:
        assert _wait(lambda: cam._latest is not None, 3.0)
        status, frame = cam.read()
        assert status.ok and frame.depth_mm.dtype == np.uint16 and frame.depth_mm.shape == (400, 640)
        model = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=np.deg2rad(42.0)).model
        assert model.detected and abs(model.rise_m - 0.16) < 0.004 and abs(model.run_m - 0.29) < 0.008
        again = cam.read()[1]
        assert again is None or again.seq > frame.seq  # a frame is never handed out twice
    finally:
        cam.close()


def test_mock_camera_disconnect_and_reconnect():
    cam = MockCamera(fps=20, disconnect_at_s=0.2, reconnect_after_s=0.3)
    cam.configure()
    cam.activate()
    try:
        assert _wait(lambda: not cam.read()[0].ok, 2.0)
        assert "disconnected" in cam.read()[0].message
        assert _wait(lambda: cam.read()[0].ok and cam.connected, 2.0)
    finally:
        cam.close()


def test_depthai_without_a_device_fails_fast_and_clearly():
    cam = DepthaiCamera()
    t0 = time.monotonic()
    with pytest.raises(DriverError, match="no OAK device"):
        cam.configure()
    assert time.monotonic() - t0 < 5.0 and cam.state is State.ERROR


def test_depthai_environment_is_set_before_import():
    code = ("import os, sys; os.environ['DEPTHAI_TELEMETRY'] = '1'; "
            "from drivers.camera import depthai_camera as d; assert 'depthai' not in sys.modules; "
            "d.import_depthai(); import json; "
            "print(json.dumps({k: os.environ.get(k) for k in d.DEPTHAI_ENV}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert json.loads(out.strip().splitlines()[-1]) == DEPTHAI_ENV


# --- configuration ----------------------------------------------------------------------------------


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="imu.prot: unknown key"):
        section({"prot": "/dev/ttyUSB0"}, "imu", "exo.toml")
    with pytest.raises(ConfigError, match="exo.toml: camera.fps: expected int/float, got str"):
        section({"fps": "thirty"}, "camera", "exo.toml")
    with pytest.raises(ConfigError, match="motors.joints.left_knee.id: missing"):
        joint({"gear_ratio": 9.0}, "left_knee")
    with pytest.raises(ConfigError, match="sign: must be 1 or -1"):
        joint({"id": 3, "sign": 2}, "left_knee")
    assert section({}, "camera")["fps"] == 30.0


def test_factory_builds_from_config():
    from drivers.factory import make_camera, make_imu, make_motors

    assert isinstance(make_camera({"driver": "mock", "fps": 10}), MockCamera)
    assert isinstance(make_camera({"driver": "depthai"}), DepthaiCamera)
    with pytest.raises(ConfigError, match="camera.driver: unknown driver 'kinect'"):
        make_camera({"driver": "kinect"})
    assert isinstance(make_imu({"driver": "witmotion", "port": "loop://"}), WitMotionImu)
    with pytest.raises(ConfigError, match="imu.port: missing"):
        make_imu({"driver": "witmotion"})
    motors, cfg = make_motors({"channel": "x", "joints": {"left_hip": {"id": 1}, "left_knee": {"id": 2, "sign": -1}}})
    assert set(motors.joints) == {"left_hip", "left_knee"} and cfg["kp"] == 60.0
    with pytest.raises(ConfigError, match="motors.joints: missing"):
        make_motors({"channel": "x"})


def test_replay_plays_images_and_clouds_in_order(tmp_path):
    import os

    from drivers.camera.replay import ReplayCamera
    from exo_service.perception.inputs import save_depth_png
    from exo_service.perception.synthetic import Pose, render

    frame = render(Scene(), Pose(), seed=2)
    save_depth_png(tmp_path / "a.png", frame.depth_m, frame.intrinsics)
    np.save(tmp_path / "b.npy", np.random.default_rng(0).uniform(0, 1, (50, 3)))
    now = time.time()
    os.utime(tmp_path / "a.png", (now, now))
    os.utime(tmp_path / "b.npy", (now + 0.2, now + 0.2))
    cam = ReplayCamera([str(tmp_path / "a.png"), str(tmp_path / "b.npy")], fps=0.0)
    cam.configure()
    cam.activate()
    try:
        first = cam.read()[1]
        assert first is not None and first.depth_mm.shape == (400, 640) and first.seq == 0
        assert cam.read()[1] is None  # the second file is 0.2 s later in the recording
        assert _wait(lambda: cam._next == 2 or cam.read()[1] is not None, 1.0)
        assert cam.read()[1] is None and cam._frames[1].points_m.shape == (50, 3)
    finally:
        cam.close()
    with pytest.raises(DriverError, match="no such file"):
        ReplayCamera([str(tmp_path / "missing.png")]).configure()
