"""A fixed-rate loop on absolute deadlines, with period statistics; SCHED_FIFO when permitted."""

from __future__ import annotations

import ctypes
import gc
import logging
import os
import subprocess
import sys
import time

import numpy as np

log = logging.getLogger("exo.loop")


def freeze_heap() -> None:
    """Collect once, then freeze what survives, before a process's timed work starts.

    What is loaded by then (numpy, scipy, open3d, numba: ~180k objects) lives as
    long as the process; frozen, a full collection never walks it again, so the
    collections that remain are short.
    """
    gc.collect()
    gc.freeze()


def release_free_memory() -> bool:
    """Hand the memory this process has freed back to the system (glibc's ``malloc_trim``); False where the
    C library has none.

    glibc keeps freed blocks for reuse, and a block still in use near the top of its heap
    keeps all the free space below it: a process that starts and stops the service again
    and again (the soak, the tests) would hold what every run freed.
    """
    try:
        libc = ctypes.CDLL(None)
        trim = libc.malloc_trim
    except (OSError, AttributeError):
        return False
    # One integer in, one out: no pointer crosses.
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    trim(0)
    return True


def make_realtime(priority: int, cpu: int, tid: int = 0, who: str = "loop") -> list[str]:
    """Pin and raise thread ``tid`` (0: this one) when configured and permitted; the log lines say what happened."""
    notes = []
    if cpu >= 0:
        try:
            os.sched_setaffinity(tid, {cpu})
            notes.append(f"{who} pinned to CPU {cpu}")
        except (OSError, AttributeError) as exc:
            notes.append(f"{who} not pinned to CPU {cpu}: {exc}")
    if priority > 0:
        try:
            # Reset on fork: a process spawned from this thread starts SCHED_OTHER, never above the loop.
            os.sched_setscheduler(tid, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
            notes.append(f"{who} runs SCHED_FIFO at priority {priority}")
        except (OSError, AttributeError) as exc:
            notes.append(f"{who} stays SCHED_OTHER (SCHED_FIFO {priority} refused: {exc})")
    for n in notes:
        log.info(n)
    return notes


def thread_scheduling() -> tuple:
    """This thread's policy, priority and CPUs, for :func:`restore_scheduling`."""
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.sched_getaffinity(0)


def restore_scheduling(saved: tuple) -> None:
    """Put this thread back as :func:`thread_scheduling` found it (after the loop has run on it)."""
    policy, priority, cpus = saved
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
        os.sched_setaffinity(0, cpus)
    except OSError as exc:
        log.warning("could not restore the thread's scheduling: %s", exc)


def spin_until(deadline_s: float) -> None:
    """Busy-wait on perf_counter (CLOCK_MONOTONIC) to ``deadline_s``, giving the GIL up on every turn.

    os.sched_yield releases the interpreter around the system call, so the device
    and telemetry threads run meanwhile, and nothing native is handed a pointer.
    """
    while time.perf_counter() < deadline_s:
        os.sched_yield()


_KEEP_AWAKE = """
import os, sys
parent, cpu = int(sys.argv[1]), int(sys.argv[2])
try:
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
except (OSError, AttributeError) as exc:
    print(f"CPU {cpu} not kept awake: {exc}", flush=True)
    sys.exit(0)
print(f"CPU {cpu} kept awake by a SCHED_IDLE process", flush=True)
while os.getppid() == parent:  # ends with the service, however that ends
    for _ in range(200000):
        pass
"""


class KeepAwake:
    """A busy process at SCHED_IDLE on the loop's CPU, so that the CPU never halts between cycles.

    On a virtual machine a halted vCPU takes up to milliseconds to wake for the
    loop's timer; a busy one is preempted at once, SCHED_IDLE giving way to any
    other thread. It costs the whole CPU: meant for VMs, not for a battery. A
    process of its own, not a thread: a thread's spin would hold the GIL at
    SCHED_IDLE, behind every other thread on the CPU, and stall the loop waiting
    for it. It exits when the service does, killed or not.
    """

    def __init__(self, cpu: int):
        self.cpu = cpu
        self.proc: subprocess.Popen | None = None
        self.note = ""

    def start(self) -> str:
        """Start the process (once); the note says whether it runs as meant."""
        if self.proc is not None:
            return self.note
        self.proc = subprocess.Popen([sys.executable, "-c", _KEEP_AWAKE, str(os.getpid()), str(self.cpu)],
                                     stdout=subprocess.PIPE, text=True, start_new_session=False)
        self.note = (self.proc.stdout.readline().strip() or
                     f"CPU {self.cpu} not kept awake: its process exited ({self.proc.poll()})")
        log.info(self.note)
        return self.note

    def stop(self) -> None:
        if self.proc is None:
            return
        self.proc.kill()
        try:
            self.proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            log.warning("the keep-awake process (pid %d) did not exit", self.proc.pid)
        if self.proc.stdout:
            self.proc.stdout.close()


class FixedRate:
    """Deadlines t0 + k / rate; sleeps to ``spin_s`` before each, then spins to it.

    A cycle whose work ends past the next deadline is an overrun; the next deadline
    stays on the grid (no drift), skipping the slots already missed (``missed``).
    A wake-up later than ``late_s`` after its deadline (the sleep overslept, the
    host paused the vCPU) is a late start, though no slot was missed. The spin
    gives the GIL up on every turn (:func:`spin_until`).
    """

    def __init__(self, rate_hz: float, spin_s: float = 0.0004, keep: int = 200_000, late_s: float | None = None):
        self.period = 1.0 / rate_hz
        self.spin_s = spin_s
        self.late_s = 0.1 * self.period if late_s is None else late_s
        self.t0 = 0.0
        self.k = 0
        self.overruns = 0
        self.missed = 0
        self.late_starts = 0
        self._wakes = np.zeros(keep)
        self._busy = np.zeros(keep)  # from each wake-up to the next wait(): the cycle's own work
        self._n = 0
        self.spin_until = spin_until

    def start(self) -> None:
        self.t0 = time.perf_counter()
        self.k = 0
        self.overruns = self.missed = self.late_starts = 0

    def wait(self) -> float:
        """Block until the next deadline; return the lateness of this wake-up (s)."""
        self.k += 1
        deadline = self.t0 + self.k * self.period
        now = time.perf_counter()
        if 0 < self._n <= len(self._busy):
            self._busy[self._n - 1] = now - self._wakes[self._n - 1]
        if now > deadline:
            late_slots = int((now - deadline) / self.period)
            self.overruns += 1
            self.missed += late_slots
            self.k += late_slots
            deadline = self.t0 + self.k * self.period
        remaining = deadline - time.perf_counter() - self.spin_s
        if remaining > 0:
            time.sleep(remaining)
        self.spin_until(deadline)
        woke = time.perf_counter()
        if woke - deadline > self.late_s:
            self.late_starts += 1
        if self._n < len(self._wakes):
            self._wakes[self._n] = woke
            self._n += 1
        return woke - deadline

    def period_errors_ms(self) -> np.ndarray:
        """|period - nominal| (ms) between consecutive wake-ups."""
        w = self._wakes[: self._n]
        return np.abs(np.diff(w) - self.period) * 1e3

    def stats(self) -> dict:
        e = self.period_errors_ms()
        if not len(e):
            return {"cycles": 0}
        busy = self._busy[: self._n - 1] * 1e3
        elapsed = time.perf_counter() - self.t0
        return {"cycles": int(self.k), "rate_hz": self.k / elapsed if elapsed > 0 else 0.0,
                "jitter_p50_ms": float(np.percentile(e, 50)), "jitter_p99_ms": float(np.percentile(e, 99)),
                "jitter_p999_ms": float(np.percentile(e, 99.9)), "jitter_max_ms": float(e.max()),
                "overruns": int(self.overruns), "missed": int(self.missed), "late_starts": int(self.late_starts),
                "late_fraction": self.late_starts / max(self.k, 1),
                "missed_fraction": self.missed / max(self.k, 1),
                "cycle_work_p50_ms": float(np.percentile(busy, 50)),
                "cycle_work_p99_ms": float(np.percentile(busy, 99)), "cycle_work_max_ms": float(busy.max())}
