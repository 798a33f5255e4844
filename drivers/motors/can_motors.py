"""The real motor adapter: one MIT-protocol controller per joint on a python-can bus."""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from dataclasses import dataclass

import can

from ..lifecycle import Component, DriverError, State, Status
from . import canerr
from .mit import ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, REPLY_LENGTHS, SET_ZERO, Ranges, decode_reply, encode_command

# Commands a joint may have outstanding; beyond this the oldest is dropped (it is counted missing anyway).
MAX_OUTSTANDING = 64
# Frames the log thread may lag behind; beyond this frames are dropped from the log, never waited for.
LOG_QUEUE = 4096


@dataclass(frozen=True)
class JointMotor:
    """A joint's controller: CAN id, encoded ranges, and the joint-to-motor mapping.

    motor position = zero_offset_rad + sign * gear_ratio * joint angle (rad).
    """

    name: str
    motor_id: int
    ranges: Ranges = Ranges()
    gear_ratio: float = 1.0
    sign: int = 1
    zero_offset_rad: float = 0.0

    def to_motor(self, joint_rad: float) -> float:
        return self.zero_offset_rad + self.sign * self.gear_ratio * joint_rad

    def to_motor_velocity(self, joint_rad_s: float) -> float:
        return self.sign * self.gear_ratio * joint_rad_s

    def to_joint(self, motor_rad: float) -> float:
        return (motor_rad - self.zero_offset_rad) / (self.sign * self.gear_ratio)

    def to_joint_velocity(self, motor_rad_s: float) -> float:
        return motor_rad_s / (self.sign * self.gear_ratio)

    def to_motor_torque(self, joint_nm: float) -> float:
        return self.sign * joint_nm / self.gear_ratio

    def to_joint_torque(self, motor_nm: float) -> float:
        return self.sign * motor_nm * self.gear_ratio

    def joint_range(self) -> tuple[float, float]:
        """The joint angles (rad) whose motor positions the encoding can carry."""
        a, b = self.to_joint(self.ranges.p_min), self.to_joint(self.ranges.p_max)
        return (min(a, b), max(a, b))


@dataclass
class JointState:
    position_rad: float = 0.0
    velocity_rad_s: float = 0.0
    torque_nm: float = 0.0
    temperature_c: int | None = None  # None: not reported (6-byte replies)
    error_code: int = 0
    t: float = 0.0


class _LogThread:
    """A can.Logger fed through a bounded queue on a thread of its own: the caller never waits on the disk.

    A write that fails (a full disk) ends the log: ``error`` says why, frames after it are counted in
    ``dropped``; the file keeps what was written before.
    """

    def __init__(self, path: str):
        self.path = path
        self._writer = can.Logger(path)
        self._queue: queue.Queue = queue.Queue(maxsize=LOG_QUEUE)
        self.dropped = 0
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="can-log", daemon=True)
        self._thread.start()

    def __call__(self, msg: can.Message) -> None:
        try:
            self._queue.put_nowait(msg)
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            msg = self._queue.get()
            if msg is None:
                break
            if self.error is not None:
                self.dropped += 1
                continue
            try:
                self._writer(msg)
            except (OSError, ValueError) as exc:  # ValueError: a write to a file closed after a failed flush
                self.error = f"CAN log {self.path}: {exc}"
                self.dropped += 1

    def stop(self) -> None:
        # The sentinel waits for room: everything queued before it is written (a disk stalled for good: 5 s).
        try:
            self._queue.put(None, timeout=5.0)
        except queue.Full:
            pass
        self._thread.join(timeout=5.0)
        if not self._thread.is_alive():
            try:
                self._writer.stop()
            except (OSError, ValueError):
                pass  # the disk that failed a write fails the last flush too: error says so already


class CanMotors(Component):
    """Commands and states of the joints' controllers; faults surface as status and counts.

    write() sends one command per joint; read() drains the replies received since.
    A reply is a standard frame on ``reply_id`` (the controllers' master id) whose
    first byte is the motor's id. Each reply answers one command, the oldest
    outstanding: a command still unanswered ``reply_timeout_s`` after it was sent is
    missed, and the joint is reported missing until it has answered
    ``recover_replies`` commands in a row: a controller that answers only some
    commands stays missing (one lost frame: about reply_timeout_s + recover_replies
    cycles). An error code in a reply is a fault for the safety layer.
    ``bitrate`` is passed to interfaces that set it (pcan, slcan, ...); socketcan's is
    set with ``ip link set can0 type can bitrate 1000000``, not here.
    """

    name = "motors"

    def __init__(self, joints: list[JointMotor], interface: str = "virtual", channel: str = "exo0",
                 bitrate: int = 1_000_000, reply_timeout_s: float = 0.005, log_path: str | None = None,
                 reply_id: int = 0, recover_replies: int = 5):
        super().__init__()
        ids = [j.motor_id for j in joints]
        if len(set(ids)) != len(ids):
            raise DriverError(f"motors: duplicate CAN ids {ids}")
        self.joints = {j.name: j for j in joints}
        self.by_id = {j.motor_id: j for j in joints}
        self.interface, self.channel, self.bitrate = interface, channel, bitrate
        if reply_id in self.by_id:
            raise DriverError(f"motors: reply id {reply_id} is also a motor's id")
        self.reply_id = reply_id
        self.error_frames = 0  # error frames received, all told
        self.bus_errors = 0  # those reporting an error of the bus (not a lost arbitration or a recovery)
        self.bus_off = False  # our controller reported bus-off and has not been heard to restart since
        self._reads = self._bus_off_read = 0  # read() calls, and the one that saw the last bus-off
        self.reply_timeout_s = reply_timeout_s
        self.log_path = log_path
        self.states = {j.name: JointState() for j in joints}
        # Send times of each joint's commands not answered yet, oldest first.
        self._outstanding: dict[str, deque[float]] = {j.name: deque(maxlen=MAX_OUTSTANDING) for j in joints}
        self.recover_replies = recover_replies
        self._streak = {j.name: 0 for j in joints}  # replies in a row since the last missed command
        self._missing = {j.name: False for j in joints}
        self.bus: can.BusABC | None = None
        self._logger: _LogThread | None = None

    def _on_configure(self) -> None:
        if self.interface == "virtual":
            kwargs = {"receive_own_messages": False}
        elif self.interface == "socketcan":
            kwargs = {}  # set with ip link; python-can's socketcan ignores it
        else:
            kwargs = {"bitrate": self.bitrate}
        try:
            self.bus = can.Bus(interface=self.interface, channel=self.channel, **kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise DriverError(f"motors: cannot open {self.interface}:{self.channel}: {exc}") from None
        if self.log_path and self._logger is None:
            self._logger = _LogThread(self.log_path)

    def _send(self, motor_id: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=motor_id, data=data, is_extended_id=False, is_rx=False,
                          timestamp=time.time(), channel=self.channel)
        self.bus.send(msg)
        if self._logger is not None:
            self._logger(msg)

    def _on_activate(self) -> None:
        for name in self.joints:
            self._outstanding[name].clear()
            self._streak[name], self._missing[name] = 0, False
        for j in self.joints.values():
            try:
                self._send(j.motor_id, ENTER_MOTOR_MODE)
            except can.CanError as exc:
                # No joint may be left in motor mode by a start that failed half way.
                self._exit_all()
                raise DriverError(f"motors: cannot enable {j.name} (id {j.motor_id}): {exc}") from None

    def _on_deactivate(self) -> None:
        failed = self._exit_all()
        if failed:
            raise DriverError(f"motors: cannot leave motor mode: {'; '.join(failed)}")

    def _exit_all(self) -> list[str]:
        """Exit motor mode on every joint, each tried whatever the others did; the failures."""
        failed = []
        for j in self.joints.values():
            try:
                self._send(j.motor_id, EXIT_MOTOR_MODE)
            except can.CanError as exc:
                failed.append(f"{j.name}: {exc}")
        return failed

    def set_zero(self, name: str) -> None:
        """Make the joint's present motor position the motor's zero (only while inactive: no motion)."""
        self.require(State.INACTIVE)
        self._send(self.joints[name].motor_id, SET_ZERO)

    def write(self, commands: dict[str, tuple[float, float, float, float, float]]) -> Status:
        """Send (position rad, velocity rad/s, kp, kd, feed-forward N m) per joint, in joint terms."""
        self.require(State.ACTIVE)
        failed = []
        # Every joint gets its command even if another's fails: an MIT controller goes on with its last one.
        for name, (p, v, kp, kd, tff) in commands.items():
            j = self.joints[name]
            # kp and kd are in the motor's own units, as the protocol carries them.
            data = encode_command(j.to_motor(p), j.to_motor_velocity(v), kp, kd, j.to_motor_torque(tff), j.ranges)
            try:
                self._send(j.motor_id, data)
            except can.CanError as exc:
                self.health.count("bus", f"motors: send failed: {name}: {exc}")
                failed.append(f"{name}: {exc}")
                continue
            self._outstanding[name].append(time.monotonic())
        if failed:
            return Status(False, f"motors: send failed: {'; '.join(failed)}")
        return Status.good()

    def _is_reply(self, msg: can.Message) -> bool:
        return (not msg.is_extended_id and not msg.is_remote_frame and msg.arbitration_id == self.reply_id
                and len(msg.data) in REPLY_LENGTHS and msg.data[0] in self.by_id)

    def read(self) -> tuple[Status, dict[str, JointState]]:
        """Drain the replies; the status names missing replies, error codes and bad frames."""
        self.require(State.ACTIVE, State.INACTIVE)
        problems, errors = [], []
        self._reads += 1
        while True:
            try:
                msg = self.bus.recv(timeout=0.0)
            except can.CanError as exc:
                self.health.count("bus", f"motors: receive failed: {exc}")
                problems.append(f"receive failed: {exc}")
                break
            if msg is None:
                break
            if self._logger is not None:
                msg.is_rx = True
                self._logger(msg)
            if msg.is_error_frame:
                self.error_frames += 1
                what = canerr.describe(msg)
                self.health.count("error_frame", f"motors: CAN error frame: {what}")
                if canerr.is_bus_off(msg):
                    self.bus_off, self._bus_off_read = True, self._reads
                elif canerr.is_recovery(msg):
                    self.bus_off = False
                if canerr.counts_as_error(msg):
                    self.bus_errors += 1
                    errors.append(what)
                continue
            if not self._is_reply(msg):
                if msg.arbitration_id == self.reply_id and not msg.is_extended_id:
                    self.health.count("bad_frame")  # on the reply id, but not a reply of ours
                continue
            reply = decode_reply(bytes(msg.data), self.by_id[msg.data[0]].ranges)
            j = self.by_id[reply.motor_id]
            outstanding = self._outstanding[j.name]
            if outstanding:
                outstanding.popleft()
                self._streak[j.name] += 1
                if self._streak[j.name] >= self.recover_replies:
                    self._missing[j.name] = False
            self.states[j.name] = JointState(j.to_joint(reply.position), j.to_joint_velocity(reply.velocity),
                                             j.to_joint_torque(reply.torque), reply.temperature_c,
                                             reply.error_code, time.monotonic())
            if self._reads > self._bus_off_read:
                self.bus_off = False  # a reply in a later read than the bus-off: the controller is on again
            self.health.ok()
        if errors:
            kinds = list(dict.fromkeys(errors))
            problems.append(f"CAN error frame{'s' if len(errors) > 1 else ''}: {len(errors)} ({'; '.join(kinds)})")
        if self.bus_off:
            problems.append("CAN bus-off: no command reaches the motors")
        now = time.monotonic()
        for name, st in self.states.items():
            if st.error_code:
                problems.append(f"{name}: error code {st.error_code}")
            outstanding = self._outstanding[name]
            missed = 0
            oldest = outstanding[0] if outstanding else now
            while outstanding and now - outstanding[0] > self.reply_timeout_s:
                outstanding.popleft()
                missed += 1
            if missed:
                self.health.count(f"missing_{name}")
                self._missing[name], self._streak[name] = True, 0
            if self._missing[name]:
                problems.append(f"{name}: no reply to {missed} command(s) (oldest {(now - oldest) * 1e3:.1f} ms), "
                                f"{self._streak[name]} of {self.recover_replies} answered in a row since")
        return (Status(False, "; ".join(problems)) if problems else Status.good()), self.states

    @property
    def log_error(self) -> str | None:
        """Why the CAN log stopped (a failed write), or None while it is written."""
        return self._logger.error if self._logger is not None else None

    def log_summary(self) -> dict | None:
        """The CAN log's path, why it stopped (None while it is written) and the frames it lost; None
        without a log."""
        lg = self._logger
        return None if lg is None else {"path": lg.path, "error": lg.error, "frames_dropped": lg.dropped}

    def _on_close(self) -> None:
        if self.bus is not None:
            if self.state in (State.ACTIVE, State.ERROR):
                self._exit_all()
            self.bus.shutdown()
        if self._logger is not None:
            self._logger.stop()
