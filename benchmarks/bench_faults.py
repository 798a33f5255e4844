"""The fault matrix and the soak run of the service on mock drivers.

``matrix``: each fault injected at three moments (standing: the loop running 1.5 s, the wearer
walking up to the stairs; stairs confirmed: with the climb waiting for its command; mid-swing: half a
second into the climb), each
(fault, moment) ``--repeat`` times. Per run: the outcome (hold, recovered, finished), the time from
the injection to the hold, the fault as published on exo/<id>/status, and an independent decode of
the run's candump log counting commands outside the joint limits or above the speed limit (1.0x the
per-cycle step plus an encoder step: must be 0).
``soak``: the mock climb, up and down in turn, repeated for ``--minutes`` in one process: resident
memory, file descriptors and threads after each climb, and any fault.
Figures go to ``--out`` (JSON) and a Markdown table to stdout.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from exo_service.service.run import ExoService  # noqa: E402
from tests.test_service import MID_CLIMB_PACE, _commands, _config, _send_command, _watch_status  # noqa: E402

MOMENTS = ("standing", "confirmed", "mid-swing")


def _stall_loop(svc, seconds=0.1):
    read = svc.motors.read

    def slow_read():
        svc.motors.read = read
        time.sleep(seconds)
        return read()

    svc.motors.read = slow_read


def _block_telemetry(svc):
    # The publisher thread blocks on every put: the loop only ever appends to a bounded queue.
    for pub in list(svc.telemetry.publishers):
        svc.telemetry.publishers[pub] = type("Blocked", (), {"put": lambda self, _: time.sleep(600)})()


def _peer_vanishes(svc, port):
    session = _watch_status(port, [])
    time.sleep(0.3)
    session.close()


class SmallDisk:
    """A tmpfs of its own for the CAN log (needs root, as mount does), filled to the last byte on
    :meth:`fill`: the log's next write fails with ENOSPC, as on a full disk."""

    def __init__(self, where: Path, size_mb: int = 64):
        self.path = where / "canfs"
        self.path.mkdir()
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_mb}m", "tmpfs", str(self.path)],
                              capture_output=True, text=True)
        if done.returncode:
            raise RuntimeError(f"cannot mount a tmpfs for the CAN log: {done.stderr.strip()}")

    def fill(self) -> None:
        with open(self.path / "filler", "wb", buffering=0) as f:
            try:
                while True:
                    f.write(b"\0" * (1 << 20))
            except OSError:
                pass
            try:
                while True:
                    f.write(b"\0" * 512)
            except OSError:
                pass

    def close(self) -> None:
        subprocess.run(["umount", "-l", str(self.path)], capture_output=True)


def _kill(which, sig):
    def act(svc):
        proc = {"perception": svc.perception.proc, "planner": svc.perception.planner, "mocks": svc.rig.process}[which]
        os.kill(proc.pid, sig)
    return act


# name: (config overrides, runtime action or None, the fault kinds that may name it; empty: no fault expected)
FAULTS = {
    "camera unplugged and replugged": ({"camera": "disconnect_at_s = {t}\nreconnect_after_s = 1.0"}, None,
                                       ("camera",)),
    "camera stalled": ({"camera": "stall_at_s = {t}\nstall_s = 60.0"}, None, ("camera",)),
    "half the frames dropped": ({"camera": "drop_every = 2"}, None, ()),
    "IMU garbage": ({}, lambda svc: svc.rig.call("imu", "start_garbage"), ("imu",)),
    # The reader drops the bad frames and resynchronises: enough good ones remain, no fault expected.
    "IMU bad checksums": ({"imu": "bit_error_rate = 0.02"}, None, ()),
    "IMU unplugged and replugged": ({}, lambda svc: (svc.rig.call("imu", "unplug"), time.sleep(1.0),
                                                    svc.rig.call("imu", "replug")), ("imu",)),
    "a motor silent": ({}, lambda svc: svc.rig.call("motors", "silence", 2), ("motor",)),
    # Late, but within the motors' 50 ms timeout with room for the host's pauses: no fault expected (the
    # driver reports the joint missing for about the delay, plus its 5 ms reply timeout).
    "a motor's replies late (20 ms)": ({}, lambda svc: svc.rig.call("motors", "delay", 2, 0.02), ()),
    "a motor error code": ({}, lambda svc: svc.rig.call("motors", "fail", 3, 1), ("motor",)),
    "CAN error frames": ({}, lambda svc: [svc.rig.call("motors", "bus_error") for _ in range(10)], ("can",)),
    "CAN bus-off (1 s)": ({}, lambda svc: svc.rig.call("motors", "bus_off", 1.0), ("can",)),
    "loop stalled 100 ms": ({}, _stall_loop, ("watchdog",)),
    "perception SIGKILL": ({}, _kill("perception", signal.SIGKILL), ("worker",)),
    "perception SIGSEGV": ({}, _kill("perception", signal.SIGSEGV), ("worker",)),
    "planner SIGKILL": ({}, _kill("planner", signal.SIGKILL), ("worker",)),
    "mock devices' process SIGKILL": ({}, _kill("mocks", signal.SIGKILL), ("mocks", "motor", "imu")),
    "zenoh peer vanishing": ({}, "peer", ()),
    "telemetry publishing blocked": ({}, _block_telemetry, ()),
    "CAN log's disk full": ({}, "disk-full", ("can-log",)),
}


def _bus_violations(log: Path, cfg: dict) -> dict:
    """Commands outside the config's joint limits, or further from the previous one than the speed limit
    allows in one cycle (plus an encoder step), decoded from the candump log by tests.test_service."""
    sf, rate = cfg["safety"], cfg["service"]["rate_hz"]
    cmds = _commands(log, cfg)
    out, total = {"outside_limits": 0, "over_speed": 0}, 0
    for name, j in cfg["joints"].items():
        lo_deg, hi_deg = sf["hip_limits_deg"] if name.endswith("hip") else sf["knee_limits_deg"]
        ends = [j["zero_offset_rad"] + j["sign"] * j["gear_ratio"] * np.deg2rad(d) for d in (lo_deg, hi_deg)]
        p = np.array(cmds.get(j["id"], []))
        total += len(p)
        if not len(p):
            continue
        quantum = (j["p_max"] - j["p_min"]) / 65535.0
        out["outside_limits"] += int(np.sum((p < min(ends) - quantum) | (p > max(ends) + quantum)))
        step = sf["max_joint_speed_rad_s"] * j["gear_ratio"] / rate + quantum
        out["over_speed"] += int(np.sum(np.abs(np.diff(p)) > step))
    out["commands"] = total
    return out


def _bus_violations_apart(log: Path, cfg: dict) -> dict:
    """:func:`_bus_violations` in a process of its own: the soak measures the service's memory, and the decoder's
    hundred thousand small objects, freed, would leave this process's allocator fragmented."""
    cfg_path = log.with_name(log.name + ".cfg.json")
    cfg_path.write_text(json.dumps(cfg, default=str))
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "decode", str(log), str(cfg_path)],
                         capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise RuntimeError(f"decoding {log} failed (exit {out.returncode}): {out.stderr.strip()[-2000:]}")
    return json.loads(out.stdout)


def run_case(fault: str, moment: str, tmp: Path) -> dict:
    overrides, action, kinds = FAULTS[fault]
    # Config-timed faults (the camera lives in perception's process), in the camera's stream time: standing at
    # 1 s (frames measured, the wearer walking up), confirmed at 3 s, mid-swing at 8 s (the 2-step climb under way).
    t = {"standing": 1.0, "confirmed": 3.0, "mid-swing": 8.0}[moment]
    ov = {k: v.format(t=t) for k, v in overrides.items()}
    if moment == "confirmed":
        ov["telemetry"] = "commands = true"
    # At 0.6 of the tests' limits the climb lasts about 9 s, from about 3 s into the stream: 8 s is mid-climb.
    cfg, port = _config(tmp, [MID_CLIMB_PACE], **ov)
    cfg["safety"]["motor_timeout_s"] = 0.05  # the demo's, not the tests' stall-proof ones
    cfg["safety"]["watchdog_s"] = 0.05
    cfg["safety"]["imu_timeout_s"] = 0.25
    cfg["safety"]["camera_timeout_s"] = 0.5
    if moment == "confirmed":
        cfg["service"]["step_trigger"] = "command"
    disk = None
    if action == "disk-full":
        try:
            disk = SmallDisk(tmp)
        except (RuntimeError, OSError) as exc:  # OSError: no mount command
            return {"fault": fault, "moment": moment, "outcome": f"not run: {exc}"}
    try:
        return _run_case(fault, moment, cfg, port, action, kinds, disk, tmp)
    finally:
        if disk is not None:
            disk.close()


def _run_case(fault, moment, cfg, port, action, kinds, disk, tmp: Path) -> dict:
    can_log = (disk.path if disk is not None else tmp) / "can.log"
    svc = ExoService(cfg, can_log=str(can_log))
    seen: list = []
    info: dict = {}

    def inject():
        end = time.monotonic() + 120
        want = {"standing": ("standing",), "confirmed": ("stairs_confirmed",), "mid-swing": ("climbing",)}[moment]
        while time.monotonic() < end and svc.sm.mode.value not in want and not svc._stop.is_set():
            time.sleep(0.005)
        if moment == "mid-swing":
            time.sleep(0.5)
        if moment == "standing":
            # The loop running for 1.5 s (past the devices' start-up grace of 1 s), the wearer still walking up.
            while time.monotonic() < end and svc._last_cycle is None and not svc._stop.is_set():
                time.sleep(0.005)
            time.sleep(1.5)
        if svc.sm.mode.value not in want:
            info["missed_moment"] = svc.sm.mode.value
            return
        info["t"], info["mode"] = time.monotonic(), svc.sm.mode.value
        try:
            if callable(action):
                action(svc)
            elif action == "peer":
                _peer_vanishes(svc, port)
            elif action == "disk-full":
                disk.fill()
        except Exception as exc:  # noqa: BLE001 - reported in the table
            info["error"] = repr(exc)
        if moment == "confirmed":
            time.sleep(1.0)
            _send_command(port, "climb")

    session = None
    try:
        svc.start()
        session = _watch_status(port, seen)
        threading.Thread(target=inject, daemon=True).start()
        summary = svc.run(0.0, 90.0)
    except Exception as exc:  # noqa: BLE001 - a case that cannot run is a row saying why
        return {"fault": fault, "moment": moment, "outcome": f"error: {exc}"}
    finally:
        svc.stop()
        if session is not None:
            session.close()
    # A fault injected now (not set in the config) is timed, and judged, from the injection on.
    injected_now = action is not None and "t" in info
    all_faults = summary["faults"]
    faults = [f for f in all_faults if not injected_now or f["t_mono"] >= info["t"]]
    deaths = [d for d in summary.get("worker_deaths", []) if not injected_now or d["t_mono"] >= info["t"]]
    held = [f for f in faults if f["held"]]
    outcome = summary["state"]
    if outcome == "finished" and faults:
        outcome = "recovered, finished"
    row = {"fault": fault, "moment": moment, "outcome": outcome, "steps": summary["steps_climbed"],
           "fault_published": next((m for s in seen for m in s.get("faults", [])), None),
           "faults": [f["message"] for f in all_faults], "kinds": [f["kind"] for f in all_faults],
           # Faults timed by the camera's or the IMU's own clock (config) have no injection instant here.
           "to_hold_ms": (held[0]["t_mono"] - info["t"]) * 1e3 if held and "t" in info and action is not None
           else None,
           # When the supervisor saw a worker's death (its sentinel), from the injection.
           "to_seen_ms": (deaths[0]["t_mono"] - info["t"]) * 1e3 if deaths and "t" in info else None,
           # The first fault of a kind that names it, held or not (the CAN log's is not held).
           "to_fault_ms": next(((f["t_mono"] - info["t"]) * 1e3 for f in faults if f["kind"] in kinds),
                               None) if "t" in info and action is not None else None,
           "injected_in": info.get("mode"), "missed_moment": info.get("missed_moment"), "error": info.get("error"),
           "restarts": summary["worker_restarts"], "imu_reconnects": summary["imu_reconnects"],
           # The first fault names the cause injected; where none is expected, none was raised (None: a fault
           # injected at run time whose moment never came, so nothing was injected).
           "true_cause": None if "t" not in info and action is not None else
           (bool(faults) and faults[0]["kind"] in kinds if kinds else not all_faults)}
    # With the disk full, the commands up to the moment it filled (the log has no more); none without a log.
    row.update(_bus_violations(can_log, cfg) if can_log.exists() else {"outside_limits": None, "over_speed": None})
    return row


def matrix(args) -> list[dict]:
    rows = []
    names = [f for f in FAULTS if not args.faults or any(s.lower() in f.lower() for s in args.faults)]
    for fault in names:
        for moment in args.moments:
            for rep in range(args.repeat):
                with tempfile.TemporaryDirectory() as d:
                    row = run_case(fault, moment, Path(d))
                row["rep"] = rep
                rows.append(row)
                print(json.dumps({k: row.get(k) for k in ("fault", "moment", "outcome", "to_hold_ms", "to_seen_ms",
                                                          "to_fault_ms", "fault_published", "outside_limits",
                                                          "over_speed")}),
                      flush=True)
    return rows


def table(rows: list[dict]) -> str:
    out = ["| fault | moment | outcome | to fault (ms) | to hold (ms) | published | outside / over speed (of) |",
           "|---|---|---|---|---|---|---|"]
    ms = lambda v: "" if v is None else f"{v:.1f}"  # noqa: E731
    for r in rows:
        out.append(f"| {r['fault']} | {r['moment']} | {r['outcome']} | {ms(r.get('to_fault_ms'))} | "
                   f"{ms(r.get('to_hold_ms'))} | {(r.get('fault_published') or '')[:70]}"
                   f" | {r.get('outside_limits', '-')} / {r.get('over_speed', '-')} ({r.get('commands', '-')}) |")
    return "\n".join(out)


def _fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def soak(minutes: float, tmp_root: str | None = None) -> dict:
    """The mock climb up and down in turn, in one process, for ``minutes``; per climb the resident memory
    (MB), open file descriptors and threads once it has stopped, and its outcome."""
    end = time.monotonic() + minutes * 60.0
    climbs = []
    k = 0
    while time.monotonic() < end or k < 4:
        with tempfile.TemporaryDirectory(dir=tmp_root) as d:
            direction = "ascending" if k % 2 == 0 else "descending"
            cfg, _ = _config(Path(d), replace=[('direction = "ascending"', f'direction = "{direction}"')])
            svc = ExoService(cfg, can_log=str(Path(d) / "can.log"))
            try:
                svc.start()
                summary = svc.run(0.0, 120.0)
            finally:
                svc.stop()
            del svc
            gc.collect()
            # The service's memory, before this harness decodes the run's CAN log.
            rss, fds, threads = _rss_mb(), _fds(), threading.active_count()
            viol = _bus_violations_apart(Path(d) / "can.log", cfg)
        climbs.append({"direction": direction, "state": summary["state"], "steps": summary["steps_climbed"],
                       "faults": [f["message"] for f in summary["faults"]], "rss_mb": rss, "fds": fds,
                       "threads": threads, "outside_limits": viol["outside_limits"],
                       "over_speed": viol["over_speed"], "commands": viol["commands"]})
        k += 1
    # From the end of the second climb (one each way: imports, first compilations and caches done).
    first, last = climbs[1], climbs[-1]
    return {"minutes": minutes, "climbs": climbs, "rss_growth_mb": last["rss_mb"] - first["rss_mb"],
            "fd_growth": last["fds"] - first["fds"], "thread_growth": last["threads"] - first["threads"],
            "max_rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
            "all_finished": all(c["state"] == "finished" and not c["faults"] for c in climbs)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("matrix")
    m.add_argument("--repeat", type=int, default=1)
    m.add_argument("--moments", nargs="+", choices=MOMENTS, default=list(MOMENTS))
    m.add_argument("--faults", nargs="*", help="substrings of the fault names to run (default: all)")
    m.add_argument("--out", default="out/bench_faults.json")
    dec = sub.add_parser("decode", help="count the bus violations of one candump log (JSON on stdout)")
    dec.add_argument("log")
    dec.add_argument("config", help="the run's configuration as JSON")
    s = sub.add_parser("soak")
    s.add_argument("--minutes", type=float, default=30.0)
    s.add_argument("--out", default="out/bench_soak.json")
    args = ap.parse_args(argv)
    if args.cmd == "decode":
        print(json.dumps(_bus_violations(Path(args.log), json.loads(Path(args.config).read_text()))))
        return 0
    import exo_service.service.run as service_run

    # A hold here ends its run as without commands: nobody will send the resume.
    service_run.HOLD_AWAITING_RESUME_S = service_run.HOLD_BEFORE_EXIT_S
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    if args.cmd == "matrix":
        rows = matrix(args)
        Path(args.out).write_text(json.dumps(rows, indent=1, default=float))
        print(table(rows))
        bad = sum((r.get("outside_limits") or 0) + (r.get("over_speed") or 0) for r in rows)
        return 1 if bad else 0
    res = soak(args.minutes)
    Path(args.out).write_text(json.dumps(res, indent=1, default=float))
    print(json.dumps({k: v for k, v in res.items() if k != "climbs"}, indent=1))
    return 0 if res["all_finished"] and res["rss_growth_mb"] <= 5 and res["fd_growth"] <= 0 else 1


if __name__ == "__main__":
    sys.exit(main())
