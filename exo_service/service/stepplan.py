"""A step's plan as the loop sees it: samples in shared memory, queried by time."""

from __future__ import annotations

from multiprocessing import shared_memory

import numpy as np

from ..gait.plan import Samples


class StepPlan(Samples):
    """t, q (4), qd (4) per sample, mapped from the planner process's shared memory (see :class:`Samples`)."""

    def __init__(self, msg: dict):
        self._shm = shared_memory.SharedMemory(name=msg["shm"])
        block = np.ndarray((msg["n"], 9), dtype=np.float64, buffer=self._shm.buf)
        self._init_samples(block[:, 0], block[:, 1:5], block[:, 5:9], msg["rate_hz"])
        self.duration = msg["duration"]
        self.phases = msg["phases"]
        self.step = msg["step"]
        self.count = msg["count"]  # steps in the climb

    def _rows(self) -> tuple:
        # The loop's first query must not copy the samples into lists (about 1 ms).
        return self.q, self.qd

    def close(self) -> None:
        self.t = self.q = self.qd = self._q = self._qd = None
        try:
            self._shm.close()
        except BufferError:
            pass
