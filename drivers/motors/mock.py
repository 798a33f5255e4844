"""Mock motor controllers: on the same python-can bus, decoding commands as the firmware does."""

from __future__ import annotations

import threading
import time

import can

from . import canerr
from .mit import SPECIAL, Ranges, decode_command, encode_reply


class MockMotor:
    """One controller: a PD law with feed-forward driving an inertia with viscous friction."""

    def __init__(self, motor_id: int, ranges: Ranges = Ranges(), inertia: float = 0.02, damping: float = 0.05,
                 position: float = 0.0):
        self.motor_id, self.ranges = motor_id, ranges
        self.inertia, self.damping = inertia, damping
        self.p, self.v, self.torque = position, 0.0, 0.0
        self.enabled = False
        self.command = (position, 0.0, 0.0, 0.0, 0.0)
        self.error_code = 0
        self.replying = True
        self.reply_delay_s = 0.0
        self.answer_every = 1  # answer only every n-th frame
        self.received = 0

    def handle(self, data: bytes) -> None:
        kind = SPECIAL.get(bytes(data))
        if kind == "enter":
            self.enabled = True
        elif kind == "exit":
            self.enabled = False
        elif kind == "zero":
            self.p = 0.0
        else:
            self.command = decode_command(bytes(data), self.ranges)

    def step(self, dt: float) -> None:
        p_ref, v_ref, kp, kd, tff = self.command
        r = self.ranges
        torque = kp * (p_ref - self.p) + kd * (v_ref - self.v) + tff if self.enabled else 0.0
        self.torque = min(max(torque, r.t_min), r.t_max)
        acc = (self.torque - self.damping * self.v) / self.inertia
        self.v += acc * dt
        self.p += self.v * dt

    def reply(self) -> bytes:
        return encode_reply(self.motor_id, self.p, self.v, self.torque, 35, self.error_code, self.ranges)


class MockMotorBus:
    """Controllers on a virtual bus, on their own thread; each command is answered as firmware would.

    Knobs per motor (by id): ``silence(id)`` (no replies), ``delay(id, s)`` (late
    replies), ``answer_every(id, n)`` (only every n-th frame answered), ``fail(id,
    code)`` (an error code in every reply), ``bus_error()`` (an error frame on
    the bus, a bus error by default) and ``bus_off(s)`` (the service's controller
    reports bus-off and nothing passes for ``s`` seconds; then it reports its
    restart). Replies go out on ``reply_id``, ``reply_len`` bytes long (8 as
    CubeMars firmware, 6 as the mini-cheetah's).
    """

    def __init__(self, motors: list[MockMotor], channel: str = "exo0", interface: str = "virtual",
                 reply_id: int = 0, reply_len: int = 8):
        self.motors = {m.motor_id: m for m in motors}
        self.reply_id, self.reply_len = reply_id, reply_len
        self.bus = can.Bus(interface=interface, channel=channel, receive_own_messages=False)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending: list[tuple[float, can.Message]] = []
        self.commands_seen = 0
        self._off_until: float | None = None  # bus-off until then: commands lost, nothing answered

    def silence(self, motor_id: int, silent: bool = True) -> None:
        self.motors[motor_id].replying = not silent

    def delay(self, motor_id: int, seconds: float) -> None:
        self.motors[motor_id].reply_delay_s = seconds

    def answer_every(self, motor_id: int, n: int) -> None:
        self.motors[motor_id].answer_every = n

    def fail(self, motor_id: int, code: int) -> None:
        self.motors[motor_id].error_code = code

    def bus_error(self, classes: int = canerr.BUSERROR | canerr.PROT) -> None:
        self.bus.send(canerr.error_frame(classes))

    def bus_off(self, seconds: float) -> None:
        self._off_until = time.monotonic() + seconds  # first: no reply may follow the bus-off frame
        self.bus.send(canerr.error_frame(canerr.BUSOFF))

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.001)
            now = time.monotonic()
            for m in self.motors.values():
                m.step(min(now - last, 0.01))
            last = now
            off = self._off_until is not None
            if off and now >= self._off_until:
                self._off_until, off = None, False
                self.bus.send(canerr.error_frame(canerr.RESTARTED))
            # Everything queued is answered now: a command cycle is several frames at once.
            while msg is not None:
                if not off and not msg.is_error_frame and msg.arbitration_id in self.motors:
                    m = self.motors[msg.arbitration_id]
                    m.handle(bytes(msg.data))
                    self.commands_seen += 1
                    m.received += 1
                    if m.replying and m.received % m.answer_every == 0:
                        reply = can.Message(arbitration_id=self.reply_id, data=m.reply()[:self.reply_len],
                                            is_extended_id=False)
                        self._pending.append((now + m.reply_delay_s, reply))
                msg = self.bus.recv(timeout=0.0)
            if self._pending:
                due = [r for r in self._pending if r[0] <= now]
                self._pending = [r for r in self._pending if r[0] > now]
                for _, reply in due:
                    self.bus.send(reply)

    def start(self) -> MockMotorBus:
        self._thread = threading.Thread(target=self._run, name="mock-motors", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.bus.shutdown()
