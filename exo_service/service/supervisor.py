"""Supervision of the service's worker processes: each death is reported with its cause, at once.

A thread waits on the processes' sentinels (readable once a process has been torn
down) and reads their /proc state every millisecond (marked exiting well before
that); the loop looks at the sentinels on every cycle too. A death reaches the
loop within milliseconds, not after the camera's timeout. The cause is the
worker's name, its signal or exit code, and the last line of the traceback it
left: each worker runs under :func:`run_worker`, which writes an escaping
exception's traceback, and faulthandler's dump on a fatal signal (SIGSEGV,
SIGABRT, ...), to a file the supervisor reads. SIGKILL leaves none.
"""

from __future__ import annotations

import faulthandler
import logging
import os
import queue
import select
import signal
import threading
import time
import traceback
from dataclasses import dataclass
from multiprocessing import connection

from drivers.spawn import name_process

log = logging.getLogger("exo.service")
# The loop waits at most this long for a dead worker's exit status (the thread waits up to a second).
LOOP_JOIN_S = 0.005
# The thread reads the processes' /proc state this often (about 6 us a process).
STAT_EVERY_S = 0.001


def run_worker(name: str, crash_path: str | None, target, *args) -> None:
    """A worker process's entry: named ``name`` (/proc/<pid>/comm), its crashes written to ``crash_path``."""
    name_process(name)
    _exit_with_parent()
    crash = open(crash_path, "w") if crash_path else None  # noqa: SIM115 - open for the process's life
    if crash is not None:
        faulthandler.enable(file=crash, all_threads=False)
    try:
        target(*args)
    except BaseException:
        if crash is not None:
            traceback.print_exc(file=crash)
            crash.flush()
        raise


def _exit_with_parent() -> None:
    """End this process when the service's does: a parent killed without its stop (SIGKILL, SIGTERM
    unhandled) left its workers measuring and planning for nobody, a core's worth each."""
    import multiprocessing as mp

    parent = mp.parent_process()
    if parent is None or parent.sentinel is None:
        return

    def wait():
        connection.wait([parent.sentinel])
        os._exit(0)

    threading.Thread(target=wait, name="exit-with-parent", daemon=True).start()


def last_traceback_line(text: str) -> str | None:
    """The line of a crash file that says where it happened: an exception's last line (its type and
    message), or for a fatal signal the innermost frame of faulthandler's dump; None if empty."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines:
        return None
    if lines[0].startswith("Fatal Python error"):
        frames = [ln for ln in lines if ln.startswith("File ")]
        return frames[0] if frames else lines[0]  # most recent call first
    return lines[-1]


def describe_exit(exitcode: int | None) -> str:
    if exitcode is None:
        return "ended (exit status not known yet)"
    if exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exited with code {exitcode}"


PF_EXITING = 0x4  # linux/sched.h: the task has begun to exit


def exit_status(stat_fd: int) -> int | None:
    """A process's exit code as multiprocessing gives it (-signal, or the status) once the kernel has begun
    to end it, read from its open /proc/<pid>/stat (state, field 3; flags, field 9; exit_code, field 52,
    the group's exit code once a fatal signal is delivered); None while it lives, or when its stat cannot
    be read (the sentinel tells then)."""
    try:
        data = os.pread(stat_fd, 4096, 0)
    except OSError:
        return None
    fields = data[data.rfind(b")") + 2:].split()
    try:
        state, flags, code = fields[0], int(fields[6]), int(fields[49])
    except (IndexError, ValueError):
        return None  # not a stat line (a descriptor reused under a stale map): the sentinel tells
    # A group exit shows its code at once (a fatal signal delivered); a stopped process shows its stop
    # signal there too (state T), and is not dead.
    if not (flags & PF_EXITING or (code and state not in (b"T", b"t"))):
        return None
    if code & 0x7F:
        return -(code & 0x7F)  # killed by a signal
    return (code >> 8) & 0xFF


@dataclass
class Death:
    worker: str
    pid: int
    exitcode: int | None
    cause: str  # "killed by SIGSEGV", "exited with code 1"
    where: str | None  # the last traceback line
    t_mono: float  # when the supervisor saw it

    @property
    def message(self) -> str:
        return f"{self.worker} process (pid {self.pid}) {self.cause}" + (f": {self.where}" if self.where else
                                                                          " (no traceback)")


class Supervisor:
    """Watches processes from a thread of its own; :meth:`deaths` gives those that ended while watched."""

    def __init__(self):
        self._procs: dict[str, tuple] = {}  # name -> (process, crash path)
        self._cached: tuple[dict, select.poll, dict] | None = None
        self._stat_fds: dict[str, int] = {}  # name -> its open /proc/<pid>/stat
        self._lock = threading.Lock()
        self._events: queue.SimpleQueue[Death] = queue.SimpleQueue()
        self._wake_r, self._wake_w = os.pipe()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="supervisor", daemon=True)
        self._thread.start()

    def watch(self, name: str, proc, crash_path: str | None = None) -> None:
        with self._lock:
            self._procs[name] = (proc, crash_path)
            self._forget(name)  # a new process under an old name
            self._cached = None
        os.write(self._wake_w, b"w")

    def unwatch(self, name: str) -> None:
        """Stop watching ``name`` (before stopping it on purpose)."""
        with self._lock:
            self._procs.pop(name, None)
            self._forget(name)
            self._cached = None
        os.write(self._wake_w, b"w")

    def deaths(self) -> list[Death]:
        """The deaths seen since the last call, the sentinels looked at now as well: the caller's loop need not
        wait for this thread to be scheduled (a poll of a few descriptors, microseconds)."""
        watched, poller, _ = self._watched()
        if watched:
            ready = {fd: None for fd, _ in poller.poll(0)}  # poll: no FD_SETSIZE limit, as select has
            if ready:
                self._take(ready, watched, time.monotonic(), join_s=LOOP_JOIN_S)
        return self._drain()

    def _drain(self) -> list[Death]:
        out = []
        while True:
            try:
                out.append(self._events.get_nowait())
            except queue.Empty:
                return out

    def _watched(self) -> tuple[dict, select.poll, dict]:
        """Sentinel -> (name, process, crash path), a poll object on the sentinels and sentinel -> an open
        /proc/<pid>/stat; made anew only after a change (the loop asks every cycle), or every time while a
        watched process has not started (no sentinel yet)."""
        with self._lock:
            if self._cached is not None:
                return self._cached
            by_sentinel = {p.sentinel: (n, p, c) for n, (p, c) in self._procs.items() if p.pid is not None}
            poller = select.poll()
            stats = {}
            for fd, (name, proc, _) in by_sentinel.items():
                poller.register(fd, select.POLLIN)
                if name not in self._stat_fds:
                    try:
                        self._stat_fds[name] = os.open(f"/proc/{proc.pid}/stat", os.O_RDONLY)
                    except OSError:
                        continue  # no procfs, or already gone: the sentinel alone
                stats[fd] = self._stat_fds[name]
            cached = by_sentinel, poller, stats
            if len(by_sentinel) == len(self._procs):
                self._cached = cached
            return cached

    def _forget(self, name: str) -> None:
        """Close ``name``'s /proc descriptor (under the lock)."""
        fd = self._stat_fds.pop(name, None)
        if fd is not None:
            os.close(fd)

    def _take(self, ready: dict, by_sentinel: dict, now: float, join_s: float) -> None:
        """Report the processes of the ``ready`` sentinels, each with the exit status /proc gave (or None)."""
        for r, status in ready.items():
            name, proc, crash = by_sentinel[r]
            with self._lock:
                if self._procs.get(name, (None,))[0] is not proc:
                    continue  # unwatched meanwhile (stopped on purpose), or taken by the other caller
                del self._procs[name]
                self._forget(name)
                self._cached = None
            if status is None:
                # Its descriptors are closed: the exit status follows within microseconds, but never wait long.
                proc.join(timeout=join_s)
                exitcode = proc.exitcode
            else:
                exitcode = status  # still being torn down: whoever stops it reaps it
            where = None
            if crash:
                try:
                    with open(crash) as f:
                        where = last_traceback_line(f.read())
                except OSError:
                    pass
            self._events.put(Death(name, proc.pid, exitcode, describe_exit(exitcode), where, now))

    def _run(self) -> None:
        # Every STAT_EVERY_S the processes' /proc state as well: the kernel marks a process exiting (a fatal
        # signal's code shows within microseconds) well before it closes the sentinel, which waits for the
        # process's teardown (10-30 ms on a busy CPU).
        while not self._stop.is_set():
            by_sentinel, _, stats = self._watched()
            ready = connection.wait([*by_sentinel, self._wake_r], timeout=STAT_EVERY_S if stats else 1.0)
            now = time.monotonic()
            if self._wake_r in ready:
                os.read(self._wake_r, 4096)
            found = {r: None for r in ready if r != self._wake_r}
            for sentinel, stat_fd in stats.items():
                if sentinel not in found:
                    status = exit_status(stat_fd)
                    if status is not None:
                        found[sentinel] = status
            if found:
                self._take(found, by_sentinel, now, join_s=1.0)

    def close(self) -> None:
        with self._lock:
            for name in list(self._stat_fds):
                self._forget(name)
        self._stop.set()
        os.write(self._wake_w, b"w")
        self._thread.join(timeout=2.0)
        for fd in (self._wake_r, self._wake_w):
            os.close(fd)
