"""A step's plan as the loop sees it: samples in shared memory, queried by time."""

from __future__ import annotations

from multiprocessing import shared_memory

import numpy as np


class StepPlan:
    """t, q (4), qd (4) per sample, mapped from the perception process's shared memory."""

    def __init__(self, msg: dict):
        self._shm = shared_memory.SharedMemory(name=msg["shm"])
        block = np.ndarray((msg["n"], 9), dtype=np.float64, buffer=self._shm.buf)
        self.t, self.q, self.qd = block[:, 0], block[:, 1:5], block[:, 5:9]
        self.rate_hz = msg["rate_hz"]
        self.duration = msg["duration"]
        self.phases = msg["phases"]
        self.step = msg["step"]
        self.count = msg["count"]  # steps in the climb
        self._last = msg["n"] - 1

    def query(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and velocities at time t into the step (clamped to it)."""
        x = t * self.rate_hz
        if x <= 0.0:
            return self.q[0], np.zeros(4)
        i = int(x)
        if i >= self._last:
            return self.q[self._last], np.zeros(4)
        f = x - i
        return self.q[i] * (1.0 - f) + self.q[i + 1] * f, self.qd[i] * (1.0 - f) + self.qd[i + 1] * f

    def close(self) -> None:
        self.t = self.q = self.qd = None
        try:
            self._shm.close()
        except BufferError:
            pass
