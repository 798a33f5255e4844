"""The fixed-rate loop's pieces: the spin that lets other threads run and the keep-awake process."""

import os
import subprocess
import sys
import threading
import time

import pytest

from exo_service.service.rtloop import FixedRate, KeepAwake, make_realtime, restore_scheduling, thread_scheduling


def test_spin_reaches_its_deadline_without_holding_the_gil():
    loop = FixedRate(500)
    counted = []

    def count():
        n, end = 0, time.perf_counter() + 0.2
        while time.perf_counter() < end:
            n += 1
        counted.append(n)

    worker = threading.Thread(target=count)
    worker.start()
    deadline = time.perf_counter() + 0.2
    loop.spin_until(deadline)
    assert time.perf_counter() >= deadline
    worker.join()
    # Had the spin held the GIL, the other thread could not have run for those 0.2 s at all.
    assert counted[0] > 10_000


def test_loop_keeps_its_grid_and_counts_overruns():
    loop = FixedRate(1000, spin_s=0.0005)
    loop.start()
    for _ in range(20):
        loop.wait()
    time.sleep(0.0105)  # a stall of ten periods
    loop.wait()
    assert loop.overruns == 1 and loop.missed >= 9
    # The next deadline is on the original grid, not shifted by the stall.
    assert (loop.t0 + loop.k * loop.period) - time.perf_counter() <= loop.period


def test_cycle_work_is_the_time_between_a_wake_up_and_the_next_wait():
    loop = FixedRate(200, spin_s=0.0005)  # 5 ms periods
    loop.start()
    loop.wait()
    for _ in range(20):
        end = time.perf_counter() + 0.002  # 2 ms of work per cycle
        while time.perf_counter() < end:
            pass
        loop.wait()
    st = loop.stats()
    assert 2.0 <= st["cycle_work_p50_ms"] < 3.0, st
    assert st["cycle_work_max_ms"] >= st["cycle_work_p99_ms"] >= st["cycle_work_p50_ms"]


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or (os.cpu_count() or 1) < 2, reason="needs 2 CPUs")
def test_keep_awake_runs_at_sched_idle_on_the_loop_cpu():
    awake = KeepAwake(1)
    try:
        note = awake.start()
        assert "kept awake by a SCHED_IDLE process" in note, note
        pid = awake.proc.pid
        assert os.sched_getscheduler(pid) == os.SCHED_IDLE and os.sched_getaffinity(pid) == {1}
    finally:
        awake.stop()
    assert awake.proc.poll() is not None


def test_keep_awake_ends_with_its_parent_however_that_ends():
    code = ("import sys, time; from exo_service.service.rtloop import KeepAwake; a = KeepAwake(0); "
            "print(a.start(), flush=True); print(a.proc.pid, flush=True); time.sleep(60)")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert "kept awake" in parent.stdout.readline()
        child = int(parent.stdout.readline())
        parent.kill()  # no stop(), no cleanup: as a SIGKILLed service
        parent.wait(10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and os.path.exists(f"/proc/{child}") and \
                open(f"/proc/{child}/stat").read().split()[2] != "Z":
            time.sleep(0.05)
        assert not os.path.exists(f"/proc/{child}") or open(f"/proc/{child}/stat").read().split()[2] == "Z"
    finally:
        parent.kill()


def _can_use_fifo() -> bool:
    try:
        return os.sched_get_priority_max(os.SCHED_FIFO) > 0 and os.geteuid() == 0
    except (AttributeError, OSError):
        return False


@pytest.mark.skipif(not _can_use_fifo(), reason="needs SCHED_FIFO (root)")
def test_processes_spawned_from_the_loop_thread_do_not_inherit_its_priority():
    seen = {}

    def loop_thread():
        saved = thread_scheduling()
        notes = make_realtime(10, -1)
        seen["notes"] = notes
        seen["during"] = os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK
        child = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                               capture_output=True, text=True, check=True)
        seen["child"] = int(child.stdout)
        restore_scheduling(saved)
        seen["after"] = thread_scheduling()
        seen["saved"] = saved

    t = threading.Thread(target=loop_thread)
    t.start()
    t.join()
    assert seen["during"] == os.SCHED_FIFO, seen["notes"]
    assert seen["child"] == os.SCHED_OTHER
    assert seen["after"] == seen["saved"]


def test_late_starts_under_a_period_are_counted_though_no_slot_is_missed(monkeypatch):
    # Every sleep oversleeps by 0.4 of a period (a host slow to wake the vCPU): each wake-up is late, none
    # a period late, so nothing is missed; the late starts must still show.
    import exo_service.service.rtloop as rtloop

    loop = FixedRate(200, spin_s=0.0005)  # 5 ms periods
    real_sleep = time.sleep
    monkeypatch.setattr(rtloop.time, "sleep", lambda s: real_sleep(s + 0.4 * loop.period))
    loop.start()
    for _ in range(20):
        loop.wait()
    monkeypatch.setattr(rtloop.time, "sleep", real_sleep)
    st = loop.stats()
    assert st["missed"] == 0 and st["late_starts"] >= 15, st
    assert st["late_fraction"] == pytest.approx(st["late_starts"] / st["cycles"])


def test_freed_memory_goes_back_to_the_system():
    from exo_service.service.rtloop import release_free_memory

    def rss_mb():
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024

    # 150 MB in small blocks, the last one kept: the free space below it stays in the process until trimmed.
    blocks = [bytes(1000) + bytes([i % 256]) for i in range(150_000)]
    keep = blocks[-1]
    del blocks
    held = rss_mb()
    assert release_free_memory()
    assert rss_mb() < held - 100, (held, rss_mb())
    assert keep[-1] == (150_000 - 1) % 256
