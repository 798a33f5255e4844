"""The exo_unix CAN interface and the mock devices' process."""

import multiprocessing as mp
import os

import can
import pytest

from drivers.lifecycle import DriverError
from drivers.mockrig import MockRig
from drivers.motors.unixcan import CAN_FRAME, pack_frame, unpack_frame
from drivers.walk import ScriptedWalk


@pytest.mark.parametrize("msg", [
    can.Message(arbitration_id=0x7FF, data=b"\x01\x02\x03", is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDEF0 & 0x1FFFFFFF, data=b"", is_extended_id=True),
    can.Message(arbitration_id=0x12, data=bytes(range(8)), is_extended_id=False),
    can.Message(arbitration_id=0x5, is_remote_frame=True, dlc=0, is_extended_id=False),
])
def test_frames_are_socketcan_can_frames(msg):
    raw = pack_frame(msg)
    assert len(raw) == 16
    can_id, length, _ = CAN_FRAME.unpack(raw)
    assert length == len(msg.data) and (can_id & 0x80000000 != 0) == msg.is_extended_id
    back = unpack_frame(raw, "x")
    assert back.equals(msg, timestamp_delta=None, check_channel=False, check_direction=False)


def test_bad_datagrams_are_errors():
    with pytest.raises(can.CanOperationError, match="datagram of 5 bytes"):
        unpack_frame(b"12345", "x")
    with pytest.raises(can.CanOperationError, match="at most 8"):
        pack_frame(can.Message(arbitration_id=1, data=bytes(12), is_fd=True))


def _echo(channel, ready):
    bus = can.Bus(interface="exo_unix", channel=channel)
    ready.set()
    msg = bus.recv(timeout=10)
    bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=bytes(msg.data)[::-1], is_extended_id=False))
    bus.recv(timeout=2)  # stay on the bus until the sender has read the answer
    bus.shutdown()


def test_frames_cross_processes_and_stale_nodes_are_cleared(tmp_path):
    channel = str(tmp_path / "bus")
    os.makedirs(channel)
    # A node that died without closing its socket leaves a file behind.
    import socket
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    dead.bind(os.path.join(channel, "node-dead.sock"))
    dead.close()
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    peer = ctx.Process(target=_echo, args=(channel, ready))
    peer.start()
    bus = can.Bus(interface="exo_unix", channel=channel)
    try:
        assert ready.wait(20)
        bus._listed = 0.0  # see the peer now, not at the next refresh
        bus.send(can.Message(arbitration_id=0x10, data=b"abc", is_extended_id=False))
        reply = bus.recv(timeout=5)
        assert reply is not None and reply.arbitration_id == 0x11 and bytes(reply.data) == b"cba"
        assert not os.path.exists(os.path.join(channel, "node-dead.sock"))
        bus.send(can.Message(arbitration_id=0x1, data=b"", is_extended_id=False))
    finally:
        bus.shutdown()
        peer.join(10)
    assert peer.exitcode == 0


def test_mock_rig_serves_calls_and_names_bad_ones(tmp_path):
    from drivers.motors.mit import Ranges

    motors = {"interface": "exo_unix", "channel": str(tmp_path / "bus"), "motors": [(1, Ranges(), 0.0)]}
    rig = MockRig(ScriptedWalk(), {"rate_hz": 100, "noise_deg": 0.0, "bit_error_rate": 0.0, "garbage_every": 0,
                                   "unplug_at_s": -1.0, "garbage_from_s": -1.0}, motors).start()
    try:
        assert rig.imu_port and os.path.exists(rig.imu_port)
        assert rig.call("motors", "silence", 1) is None
        with pytest.raises(DriverError, match="motors.nope"):
            rig.call("motors", "nope")
    finally:
        rig.stop()


def test_mock_motors_need_a_bus_that_spans_processes():
    with pytest.raises(DriverError, match="use exo_unix"):
        MockRig(ScriptedWalk(), None, {"interface": "virtual", "channel": "x", "motors": []})


def _exit_at_once(conn, *args):
    conn.close()


def test_a_rig_process_that_dies_at_start_is_a_clear_error(monkeypatch):
    import drivers.mockrig as mockrig

    monkeypatch.setattr(mockrig, "_rig_main", _exit_at_once)
    with pytest.raises(DriverError, match="exited before it was ready"):
        MockRig(ScriptedWalk()).start()


def test_spawned_children_get_one_blas_thread_and_the_parent_keeps_its_environment(monkeypatch):
    from drivers.spawn import start_process

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_report_env, args=(child,))
    start_process(proc)
    assert parent.recv() == "1"
    proc.join(10)
    assert "OPENBLAS_NUM_THREADS" not in os.environ


def _report_env(conn):
    conn.send(os.environ.get("OPENBLAS_NUM_THREADS"))
