"""The mock devices in a process of their own: the IMU behind a pty, the motors on an ``exo_unix`` bus.

In the control loop's process the mocks would hold its GIL for every frame they
answer; real devices never do. Here they sit on the far side of real byte streams
(a pseudo-terminal, SocketCAN frames over unix sockets), as hardware would, and
fault injection reaches them through :meth:`MockRig.call`.
"""

from __future__ import annotations

import multiprocessing as mp
import os

from .lifecycle import DriverError
from .spawn import settle, start_process

# The mock devices' nice value where the process may raise its priority (root, CAP_SYS_NICE).
MOCKS_NICE = -10
# Interfaces that carry frames between processes; python-can's virtual bus does not.
SHARED_INTERFACES = ("exo_unix", "socketcan")


def _rig_main(conn, imu: dict | None, motors: dict | None, walk, cpu: int) -> None:
    settle(cpu, name="exo-mocks")
    # The devices this stands for answer on processors of their own, whatever the host does: ahead of the
    # workers where they share a CPU (workers starting up starved it past the motors' 50 ms timeout).
    try:
        os.setpriority(os.PRIO_PROCESS, 0, MOCKS_NICE)
    except (PermissionError, AttributeError):
        pass  # unprivileged: at the workers' priority, as before
    from .imu.mock import MockImuWriter
    from .motors.mock import MockMotor, MockMotorBus

    devices = {}
    try:
        if imu is not None:
            devices["imu"] = MockImuWriter(walk, imu["rate_hz"], imu["noise_deg"], imu["bit_error_rate"],
                                           imu["garbage_every"], imu["unplug_at_s"],
                                           garbage_from_s=imu["garbage_from_s"]).start()
        if motors is not None:
            devices["motors"] = MockMotorBus([MockMotor(i, r, position=p) for i, r, p in motors["motors"]],
                                             channel=motors["channel"], interface=motors["interface"]).start()
    except Exception as exc:  # noqa: BLE001 - reported to the service, which fails to start
        conn.send(("error", f"mock devices: {exc}"))
        return
    conn.send(("ready", devices["imu"].port if "imu" in devices else None))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            break
        if msg[0] == "stop":
            break
        _, device, method, args = msg
        try:
            conn.send(("ok", getattr(devices[device], method)(*args)))
        except Exception as exc:  # noqa: BLE001 - a bad call is the caller's error, not the rig's
            conn.send(("error", f"{device}.{method}: {exc!r}"))
    for dev in devices.values():
        dev.stop()


class MockRig:
    """Starts the mock IMU and motors in a spawned process; :attr:`imu_port` is the IMU's pty."""

    def __init__(self, walk, imu: dict | None = None, motors: dict | None = None, cpu: int = -1):
        """``imu``: the imu config section; ``motors``: {"interface", "channel", "motors": [(id, Ranges, position)]}."""
        if motors is not None and motors["interface"] not in SHARED_INTERFACES:
            raise DriverError(f"motors: the mock motors run in their own process; interface "
                              f"{motors['interface']!r} does not reach it (use exo_unix)")
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_rig_main, args=(child, imu, motors, walk, cpu), name="exo-mocks",
                                 daemon=True)
        self.imu_port: str | None = None

    def start(self, timeout_s: float = 30.0) -> MockRig:
        start_process(self._proc)
        try:
            if not self._conn.poll(timeout_s):
                self.stop()
                raise DriverError(f"mock devices: not ready after {timeout_s:.0f} s")
            kind, value = self._conn.recv()
        except EOFError:
            self._proc.join(timeout=1.0)
            self.stop()
            raise DriverError(f"mock devices: their process exited before it was ready "
                              f"(exit code {self._proc.exitcode})") from None
        if kind != "ready":
            self.stop()
            raise DriverError(value)
        self.imu_port = value
        return self

    @property
    def process(self):
        """The rig's process (for a supervisor to watch)."""
        return self._proc

    def call(self, device: str, method: str, *args, timeout_s: float = 10.0):
        """Call ``method`` of the mock ``device`` ("imu" or "motors") in the rig, e.g. ("motors", "silence", 2)."""
        self._conn.send(("call", device, method, args))
        if not self._conn.poll(timeout_s):
            raise DriverError(f"mock devices: no answer to {device}.{method} within {timeout_s:.0f} s")
        kind, value = self._conn.recv()
        if kind != "ok":
            raise DriverError(value)
        return value

    def stop(self) -> None:
        if self._proc.is_alive():
            try:
                self._conn.send(("stop",))
            except (OSError, BrokenPipeError):
                pass
            self._proc.join(timeout=3.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=1.0)
        self._conn.close()
