"""A mock IMU: writes WitMotion frames into a pseudo-terminal, which the real adapter opens as a device."""

from __future__ import annotations

import os
import select
import tempfile
import threading
import time
import tty

import numpy as np

from ..walk import ScriptedWalk
from .witmotion import ACCEL, ANGLE, GYRO, RATE_CODES, REG_RRATE, G, encode

_RATE_OF_CODE = {code: hz for hz, code in RATE_CODES.items()}


class MockImuWriter:
    """Frames at ``rate_hz`` following the walk's pitch, into a pty whose path is :attr:`port`.

    Knobs: ``noise_deg`` on the angles, ``bit_error_rate`` (a random bit flipped in a
    byte), ``garbage_every`` (random bytes between frames), ``garbage_from_s`` (only
    garbage from then on), ``unplug_at_s`` (the pty closes, as a pulled cable; ``replug()``
    brings a new one at the same :attr:`port`, a symlink as under /dev/serial/by-id).
    It takes the sensor's commands (FF AA register low high) from the pty, keeps
    them in :attr:`commands`, and follows a new output rate (RRATE); the baud rate
    means nothing on a pty. ``takes_commands=False``: a sensor that ignores them.
    """

    def __init__(self, walk: ScriptedWalk | None = None, rate_hz: float = 100.0, noise_deg: float = 0.0,
                 bit_error_rate: float = 0.0, garbage_every: int = 0, unplug_at_s: float = -1.0, seed: int = 0,
                 garbage_from_s: float = -1.0, takes_commands: bool = True):
        self.walk = walk or ScriptedWalk()
        self.rate_hz, self.noise_deg = rate_hz, noise_deg
        self.bit_error_rate, self.garbage_every, self.unplug_at_s = bit_error_rate, garbage_every, unplug_at_s
        self.garbage_from_s = garbage_from_s
        self._rng = np.random.default_rng(seed)
        # The device's path stays while its pty changes with each plug, as /dev/serial/by-id/... does.
        self._link_dir = tempfile.mkdtemp(prefix="exo-mock-imu-")
        self.port = os.path.join(self._link_dir, "tty")
        self._plug()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames_written = 0
        self.t0 = time.monotonic()
        self.takes_commands = takes_commands
        self.commands: list[bytes] = []
        self._inbox = bytearray()

    def frames(self, t: float) -> bytes:
        """The three frames (acceleration, rate, angles) of the walk at time t, with noise."""
        _, _, pitch_deg = self.walk.pose(t)
        pitch = -np.deg2rad(pitch_deg + self._rng.normal(0.0, self.noise_deg) if self.noise_deg else pitch_deg)
        roll = np.deg2rad(self._rng.normal(0.0, self.noise_deg)) if self.noise_deg else 0.0
        accel = [G * np.sin(pitch), 0.0, G * np.cos(pitch)]
        return encode(ACCEL, accel + [3600]) + encode(GYRO, [0.0, 0.0, 0.0]) + encode(ANGLE, [roll, pitch, 0.0])

    def _corrupt(self, data: bytes) -> bytes:
        if self.bit_error_rate <= 0:
            return data
        arr = bytearray(data)
        flips = self._rng.random(len(arr)) < self.bit_error_rate
        for i in np.flatnonzero(flips):
            arr[i] ^= 1 << int(self._rng.integers(0, 8))
        return bytes(arr)

    def _take_commands(self) -> None:
        while True:
            try:
                if self._master < 0 or not select.select([self._master], [], [], 0)[0]:
                    break
                chunk = os.read(self._master, 256)
            except (OSError, ValueError):
                return  # unplugged
            if not chunk:
                return
            self._inbox.extend(chunk)
        while (i := self._inbox.find(b"\xff\xaa")) >= 0 and len(self._inbox) - i >= 5:
            cmd = bytes(self._inbox[i:i + 5])
            del self._inbox[:i + 5]
            self.commands.append(cmd)
            if self.takes_commands and cmd[2] == REG_RRATE and cmd[3] in _RATE_OF_CODE:
                self.rate_hz = _RATE_OF_CODE[cmd[3]]

    def _run(self) -> None:
        next_t = time.monotonic()
        k = 0
        while not self._stop.is_set():
            self._take_commands()
            period = 1.0 / self.rate_hz
            t = time.monotonic() - self.t0
            if 0 <= self.unplug_at_s <= t:
                self.unplug()
                return
            data = self.frames(t)
            if 0 <= self.garbage_from_s <= t:
                # A babbling device: bytes, but never a valid frame.
                data = bytes(self._rng.integers(0, 256, len(data), dtype=np.uint8)).replace(b"\x55", b"\xaa")
            elif self.garbage_every and k % self.garbage_every == self.garbage_every - 1:
                data = bytes(self._rng.integers(0, 256, int(self._rng.integers(1, 24)), dtype=np.uint8)) + data
            try:
                os.write(self._master, self._corrupt(data))
            except OSError:
                return
            self.frames_written += 1
            k += 1
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def start(self) -> MockImuWriter:
        self.t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="mock-imu", daemon=True)
        self._thread.start()
        return self

    def start_garbage(self) -> None:
        """Only garbage from now on."""
        self.garbage_from_s = time.monotonic() - self.t0

    def _plug(self) -> None:
        self._master, self._slave = os.openpty()
        # Raw mode: the bytes pass untouched (no newline translation, no echo).
        tty.setraw(self._slave)
        tty.setraw(self._master)
        tmp = self.port + ".new"
        os.symlink(os.ttyname(self._slave), tmp)
        os.replace(tmp, self.port)

    def unplug(self) -> None:
        """Close both ends of the pty: the reader sees the device vanish, and so does its path."""
        fds, (self._master, self._slave) = (self._master, self._slave), (-1, -1)  # the writer stops first
        for fd in fds:
            if fd < 0:
                continue
            try:
                os.close(fd)
            except OSError:
                pass
        try:
            os.unlink(self.port)
        except OSError:
            pass

    def replug(self) -> None:
        """Plugged in again (after :meth:`unplug`): a new pty at the same path, frames from now on."""
        if self._master >= 0:
            self.unplug()  # plugged in without having been pulled out: as out and in again
        if self._thread is not None:
            self._thread.join(timeout=1.0)  # it ends at the unplug
        self.unplug_at_s = -1.0
        self._plug()
        self._thread = threading.Thread(target=self._run, name="mock-imu", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.unplug()
        try:
            os.rmdir(self._link_dir)
        except OSError:
            pass
