"""The service's workers supervised: named processes, deaths as faults with their cause, restarts, resume."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from drivers.mockrig import MOCKS_NICE
from exo_service.service.resume import StandingMove
from exo_service.service.supervisor import last_traceback_line
from tests.test_service import GIVE_UP_S, REPO, _check_bus_is_safe, _config, _run, _send_command, _when_climbing
from tests.waiting import wait_for


def _comm(pid: int) -> str | None:
    try:
        with open(f"/proc/{pid}/comm") as f:
            return f.read().strip()
    except OSError:
        return None  # gone


def _wait(cond, timeout_s=GIVE_UP_S, every_s=0.02):
    return wait_for(cond, timeout_s, every_s)


def test_every_process_of_the_service_is_named(tmp_path):
    from exo_service.service.run import ExoService

    cfg, _ = _config(tmp_path)
    svc = ExoService(cfg)
    try:
        svc.start()
        procs = {"exo-perception": svc.perception.proc.pid, "exo-planner": svc.perception.planner.pid,
                 "exo-mocks": svc.rig.process.pid}
        # Each names itself first thing, once its interpreter is up.
        assert _wait(lambda: all(_comm(pid) == name for name, pid in procs.items()), 30), \
            {name: _comm(pid) for name, pid in procs.items()}
        # The mock devices ahead of perception on a shared CPU, where the process may raise its priority, and
        # the planner level with them once warmed up (the first plan is on the way to the climb).
        if os.geteuid() == 0:
            def nice():
                return {name: os.getpriority(os.PRIO_PROCESS, pid) for name, pid in procs.items()}
            apart = cfg["service"]["loop_cpu"] >= 0 and 0 <= cfg["service"]["planner_cpu"] != cfg["service"]["loop_cpu"]
            assert apart  # as the demo's config places them
            assert _wait(lambda: nice()["exo-planner"] == MOCKS_NICE, 60), nice()
            assert nice()["exo-mocks"] == MOCKS_NICE < nice()["exo-perception"], nice()
    finally:
        svc.stop()
    # The main process, as exo-service run names it.
    out = subprocess.run([sys.executable, "-c", "from drivers.spawn import name_process; name_process('exo-service');"
                          "print(open('/proc/self/comm').read().strip())"], capture_output=True, text=True,
                         timeout=60, check=True)
    assert out.stdout.strip() == "exo-service"


def test_a_perception_death_while_standing_is_a_fault_a_restart_and_the_climb_goes_on(tmp_path):
    cfg, port = _config(tmp_path)

    def kill_early(svc):
        pid = svc.perception.proc.pid
        assert svc.sm.mode.value == "standing"  # warming up, long before a confirmation
        os.kill(pid, signal.SIGKILL)

    summary, log, seen = _run(cfg, tmp_path, None, kill_early, port)
    deaths = summary["worker_deaths"]
    assert [(d["worker"], d["cause"], d["mode"]) for d in deaths] == [("perception", "killed by SIGKILL",
                                                                       "standing")], deaths
    assert summary["worker_restarts"] == 1
    worker_faults = [f for f in summary["faults"] if f["kind"] == "worker"]
    assert len(worker_faults) == 1 and not worker_faults[0]["held"], summary["faults"]
    assert "perception process" in worker_faults[0]["message"] and "SIGKILL" in worker_faults[0]["message"]
    assert summary["state"] == "finished" and summary["steps_climbed"] == summary["scene"]["steps"], summary
    assert any("SIGKILL" in " ".join(s["faults"]) for s in seen), seen[-1:]
    _check_bus_is_safe(log, cfg)


@pytest.mark.parametrize(("worker", "sig"), [("perception", signal.SIGSEGV), ("planner", signal.SIGKILL)])
def test_a_worker_death_mid_climb_holds_at_once_with_its_cause(tmp_path, worker, sig):
    cfg, port = _config(tmp_path)
    killed = {}

    def kill(svc):
        proc = svc.perception.proc if worker == "perception" else svc.perception.planner
        killed["t"] = time.monotonic()
        os.kill(proc.pid, sig)

    summary, log, seen = _run(cfg, tmp_path, None, lambda svc: _when_climbing(svc, kill, after_s=0.5), port)
    assert killed, "never climbing"
    assert summary["state"] == "hold", summary["transitions"]
    fault = summary["faults"][0]
    assert fault["kind"] == "worker" and fault["held"] and fault["mode"] == "climbing", summary["faults"]
    assert f"{worker} process" in fault["message"] and f"killed by {sig.name}" in fault["message"], fault
    if sig == signal.SIGSEGV:
        # faulthandler's dump names where it was: the innermost frame of the worker's main thread.
        assert 'File "' in fault["message"] and ", line " in fault["message"], fault
    # Held by the supervisor, not by the camera's timeout (0.5 s) or a stale plan; bounded for a loaded host.
    assert fault["t_mono"] - killed["t"] < 0.3, fault["t_mono"] - killed["t"]
    assert any(f"{worker} process" in " ".join(s["faults"]) for s in seen), seen[-1:]
    _check_bus_is_safe(log, cfg)


def test_a_worker_that_keeps_dying_stops_further_climbs(tmp_path):
    cfg, _ = _config(tmp_path, service="worker_restarts = 1\nrestart_backoff_s = 0.1")
    pids = []

    def kill_twice(svc):
        for _ in range(2):
            assert _wait(lambda: svc.perception.proc.pid not in pids and svc.perception.proc.is_alive(), 30)
            pids.append(svc.perception.proc.pid)
            os.kill(pids[-1], signal.SIGKILL)

    summary, log, _ = _run(cfg, tmp_path, None, kill_twice)
    assert len(summary["worker_deaths"]) == 2 and summary["worker_restarts"] == 1, summary["worker_deaths"]
    assert summary["state"] == "hold" and summary["steps_climbed"] == 0
    assert "restarts spent" in summary["faults"][-1]["message"] and summary["faults"][-1]["held"]
    assert not any(b == "climbing" for _, a, b in summary["transitions"])
    _check_bus_is_safe(log, cfg)


def test_resume_after_the_fault_has_cleared_stands_then_climbs_again(tmp_path):
    cfg, port = _config(tmp_path, telemetry="commands = true")
    said = {}

    def silence_then_resume(svc):
        _when_climbing(svc, lambda s: s.rig.call("motors", "silence", 2), after_s=0.8)
        assert _wait(lambda: svc.sm.mode.value == "hold", 10)
        _send_command(port, "resume")  # the motor is still silent: refused
        assert _wait(lambda: svc.resume_refusals, 10)
        svc.rig.call("motors", "silence", 2, False)
        said["held_at"] = svc.safety.last.copy()
        # As an operator would: again until granted (the devices must have been well for 0.5 s, and the
        # camera's frames measured lately, which a loaded host delays).
        end = time.monotonic() + 60
        while time.monotonic() < end and svc.sm.mode.value == "hold":
            _send_command(port, "resume")
        assert svc.sm.mode.value in ("resuming", "standing", "stairs_confirmed", "climbing", "finished")

    summary, log, seen = _run(cfg, tmp_path, None, silence_then_resume, port)
    modes = [b for _, a, b in summary["transitions"]]
    assert modes[:4] == ["standing", "stairs_confirmed", "climbing", "hold"], modes
    assert modes[4:6] == ["resuming", "standing"], modes
    assert summary["resumes"] == 1 and "the motors not well yet" in summary["resume_refusals"][0], summary
    assert not np.allclose(said["held_at"], 0.0)  # held mid-step: the move to standing had somewhere to go
    # Back on its feet, the service measured the stairs again and climbed them.
    assert summary["state"] == "finished" and modes[-2:] == ["climbing", "finished"], modes
    _check_bus_is_safe(log, cfg)


def test_the_move_to_standing_keeps_the_speed_acceleration_and_jerk_limits():
    start = np.deg2rad([40.0, 90.0, -10.0, 5.0])
    move = StandingMove(start, np.zeros(4), max_speed=3.0, max_accel=10.0, max_jerk=100.0)
    dt = 1e-4
    t = np.arange(0.0, move.duration + dt, dt)
    q = np.array([move.query(x) for x in t])
    v, a = np.diff(q, axis=0) / dt, np.diff(q, 2, axis=0) / dt**2
    j = np.diff(q, 3, axis=0) / dt**3
    assert np.allclose(q[0], start) and np.allclose(q[-1], 0.0)
    assert np.abs(v).max() <= 3.0 and np.abs(a).max() <= 10.0 * 1.001 and np.abs(j).max() <= 100.0 * 1.01
    # The tightest limit is met (the move is no slower than it must be).
    assert max(np.abs(v).max() / 3.0, np.abs(a).max() / 10.0, np.abs(j).max() / 100.0) > 0.97


def test_the_cause_read_from_a_crash_file():
    dump = ('Fatal Python error: Segmentation fault\n\nCurrent thread 0x7f (most recent call first):\n'
            '  File "/x/perception_worker.py", line 130 in _worker\n  File "/x/supervisor.py", line 35 in run_worker\n')
    assert last_traceback_line(dump) == 'File "/x/perception_worker.py", line 130 in _worker'
    exc = 'Traceback (most recent call last):\n  File "/x/a.py", line 3, in f\nValueError: bad frame\n'
    assert last_traceback_line(exc) == "ValueError: bad frame"
    assert last_traceback_line("") is None


def test_the_workers_end_with_the_service(tmp_path):
    # A service killed outright (no stop) must not leave its workers running for nobody.
    script = tmp_path / "svc.py"
    script.write_text(
        "import sys, time\n"
        f"sys.path.insert(0, {str(REPO)!r})\n"
        "from pathlib import Path\n"
        "from exo_service.service.run import ExoService\n"
        "from tests.test_service import _config\n"
        "if __name__ == '__main__':\n"
        f"    cfg, _ = _config(Path({str(tmp_path)!r}))\n"
        "    svc = ExoService(cfg)\n"
        "    svc.start()\n"
        "    print(svc.perception.proc.pid, svc.perception.planner.pid, flush=True)\n"
        "    time.sleep(600)\n")
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in proc.stdout.readline().split()]
        assert len(pids) == 2
        proc.kill()
        proc.wait(timeout=30)
        assert _wait(lambda: not any((_comm(p) or "").startswith("exo-") for p in pids), 30), \
            [_comm(p) for p in pids]
    finally:
        if proc.poll() is None:
            proc.kill()


class _FakeProcess:
    """A process as the supervisor sees one: a pid, a sentinel that reads at its end, an exit code."""

    def __init__(self, fd: int | None = None, pid: int | None = 4242, exitcode: int = -9):
        self.pid, self.sentinel, self.exitcode = pid, fd, exitcode

    def join(self, timeout=None):
        pass


def _pipe_at(fd_wanted: int | None = None):
    r, w = os.pipe()
    if fd_wanted is not None:
        os.dup2(r, fd_wanted)
        os.close(r)
        r = fd_wanted
    return r, w


def test_the_loop_sees_a_death_itself_at_any_descriptor_and_once():
    import resource

    from exo_service.service.supervisor import Supervisor

    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    high = 1500 if soft > 1600 else None  # past select's FD_SETSIZE of 1024, where the limit allows
    sup = Supervisor()
    r, w = _pipe_at(high)
    try:
        sup._stop.set()  # the thread gone: only the loop's own look at the sentinels is left
        os.write(sup._wake_w, b"w")
        sup._thread.join(timeout=2.0)
        sup.watch("perception", _FakeProcess(r))
        assert sup.deaths() == []
        os.close(w)  # the process ends: its sentinel reads
        (death,) = sup.deaths()
        assert death.worker == "perception" and death.cause == "killed by SIGKILL"
        assert sup.deaths() == []  # reported once
    finally:
        os.close(r)
        for fd in (sup._wake_r, sup._wake_w):
            os.close(fd)


def test_a_process_watched_before_it_started_is_seen_when_it_ends():
    from exo_service.service.supervisor import Supervisor

    sup = Supervisor()
    r, w = os.pipe()
    proc = _FakeProcess(None, pid=None)
    try:
        sup.watch("planner", proc)
        assert sup.deaths() == []
        proc.pid, proc.sentinel = 4343, r  # started after it was watched
        os.close(w)
        assert wait_for(lambda: [d.worker for d in sup.deaths()] == ["planner"], 3.0)
    finally:
        sup.close()
        os.close(r)


def _stat_line(state="S", flags=0x400100, exit_code=0, comm="exo-perc (x) y"):
    # /proc/<pid>/stat: pid (comm) then fields 3..52; state is field 3, flags 9, exit_code 52.
    rest = [state] + ["0"] * 49
    rest[6], rest[49] = str(flags), str(exit_code)
    return f"4242 ({comm}) {' '.join(rest)}\n".encode()


@pytest.mark.parametrize("line, status", [
    (_stat_line(), None),                                 # alive
    (_stat_line("R", exit_code=9), -9),                   # SIGKILL delivered: the group's code at once
    (_stat_line("R", flags=0x400104, exit_code=0x8B), -11),  # exiting, SIGSEGV with a core dump bit
    (_stat_line("R", flags=0x400104, exit_code=1 << 8), 1),   # exiting with status 1
    (_stat_line("T", exit_code=19), None),                # stopped (SIGSTOP): not dead
    (b"4242 (short) S 1 2\n", None),                      # too few fields: the sentinel tells
    (b"not a stat line at all\n" * 4, None),
])
def test_the_exit_status_read_from_proc(tmp_path, line, status):
    from exo_service.service.supervisor import exit_status

    path = tmp_path / "stat"
    path.write_bytes(line)
    fd = os.open(path, os.O_RDONLY)
    try:
        assert exit_status(fd) == status
    finally:
        os.close(fd)


def test_a_killed_worker_is_seen_before_its_teardown_ends_and_a_stopped_one_is_not_dead():
    import multiprocessing as mp

    from exo_service.service.supervisor import Supervisor

    ctx = mp.get_context("spawn")
    proc = ctx.Process(target=time.sleep, args=(60,))
    proc.start()
    sup = Supervisor()
    try:
        sup.watch("planner", proc)
        assert wait_for(lambda: sup._stat_fds, 2.0)  # its /proc state opened
        os.kill(proc.pid, signal.SIGSTOP)
        time.sleep(0.1)
        assert sup.deaths() == []
        os.kill(proc.pid, signal.SIGCONT)
        os.kill(proc.pid, signal.SIGKILL)
        deaths = []
        assert wait_for(lambda: deaths.extend(sup.deaths()) or deaths, 3.0)
        assert [(d.worker, d.cause) for d in deaths] == [("planner", "killed by SIGKILL")]
    finally:
        sup.close()
        proc.kill()
        proc.join()
