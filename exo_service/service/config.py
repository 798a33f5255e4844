"""Service configuration: TOML files validated at start; every error names the key and the file."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from drivers.config import ConfigError, Key, _check, joint, section

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SERVICE_KEYS: dict[str, dict[str, Key]] = {
    "service": {
        "id": Key(str, "exo1", "name in the telemetry keys exo/<id>/..."),
        "rate_hz": Key((int, float), 500.0, "control loop rate"),
        "duration_s": Key((int, float), 0.0, "stop after this long (0: when the climb is done)"),
        "step_trigger": Key(str, "auto", "auto: climb once the stairs are confirmed; command: on a zenoh command"),
        "realtime": Key(bool, False, "run the loop SCHED_FIFO (needs CAP_SYS_NICE or LimitRTPRIO)"),
        "rt_priority": Key(int, 80, "SCHED_FIFO priority"),
        "loop_cpu": Key(int, -1, "pin the loop to this CPU (-1: no pinning)"),
        "perception_cpu": Key(int, -1, "pin the perception process to this CPU (-1: no pinning)"),
        "perception_nice": Key(int, 5, "nice increment of the perception process (0..19)"),
        "planner_cpu": Key(int, -1, "pin the gait planner's process to this CPU (-1: no pinning)"),
        "mocks_cpu": Key(int, -1, "pin the mock devices' process to this CPU (-1: no pinning)"),
        "confirm_frames": Key(int, 5, "consecutive agreeing measurements that confirm a staircase"),
        "confirm_tolerance_mm": Key((int, float), 8.0, "how close they must agree (rise and run)"),
        "confirm_min_confidence": Key((int, float), 0.1, "each of them at least this confident (0..1)"),
        "spin_s": Key((int, float), 0.0004, "the loop spins (instead of sleeping) this long before a deadline"),
        "keep_cpu_awake": Key(bool, False, "a SCHED_IDLE busy thread keeps the loop's CPU from halting (VMs)"),
        "worker_restarts": Key(int, 3, "restarts of the perception and planner processes after a death, at most"),
        "restart_backoff_s": Key((int, float), 0.5, "wait before the first restart, doubled for each next one"),
    },
    "scene": {
        "kind": Key(str, "stairs", "mock scene: stairs, flat, ramp, curb, clutter"),
        "direction": Key(str, "ascending", "ascending or descending"),
        "rise_mm": Key((int, float), 150.0, ""),
        "rises_mm": Key(list, [], "each step's own rise, nearest first (steps of them); empty: rise_mm for all"),
        "run_mm": Key((int, float), 280.0, ""),
        "steps": Key(int, 3, ""),
        "first_step_mm": Key((int, float), 600.0, "from where the wearer stops to the first riser or edge"),
        "camera_height_mm": Key((int, float), 1100.0, ""),
        "pitch_deg": Key((int, float), 40.0, "camera pitch down"),
    },
    "gait": {
        "max_joint_speed_rad_s": Key((int, float), 3.0, ""),
        "max_joint_accel_rad_s2": Key((int, float), 30.0, ""),
        "max_joint_jerk_rad_s3": Key((int, float), 500.0, "joint jerk limit of the gait's motions"),
        "clearance_mm": Key((int, float), 30.0, ""),
        "speed": Key((int, float), 1.0, "the gait's pace, a fraction of its speed, acceleration and jerk limits "
                                        "(0.1 for a wearer's first steps .. 1.0)"),
    },
    "safety": {
        "hip_limits_deg": Key(list, [-20.0, 110.0], "joint limits enforced on every setpoint"),
        "knee_limits_deg": Key(list, [0.0, 120.0], ""),
        "max_joint_speed_rad_s": Key((int, float), 3.0, "no two consecutive setpoints further apart than this"),
        "camera_timeout_s": Key((int, float), 0.5, "no frame this long while climbing: hold"),
        "imu_timeout_s": Key((int, float), 0.1, "IMU silent this long: hold"),
        "motor_timeout_s": Key((int, float), 0.02, "a motor silent this long: hold"),
        "max_can_errors": Key(int, 5, "this many CAN errors (error frames, failed sends or receives) "
                                      "within a second: hold; a bus-off holds at once"),
        "watchdog_s": Key((int, float), 0.05, "the loop silent this long: the watchdog holds the posture"),
        "max_joint_accel_rad_s2": Key((int, float), 10.0, "the move to standing on resume: acceleration limit"),
        "max_joint_jerk_rad_s3": Key((int, float), 100.0, "the move to standing on resume: jerk limit"),
        "resume_healthy_s": Key((int, float), 0.5, "resume only once every device has been healthy this long"),
    },
    "telemetry": {
        "enabled": Key(bool, True, "publish over zenoh"),
        "mode": Key(str, "peer", "zenoh mode"),
        "listen": Key(list, ["tcp/127.0.0.1:7447"], "zenoh listen endpoints (loopback only by default)"),
        "connect": Key(list, [], "zenoh connect endpoints"),
        "decimation": Key(int, 25, "publish every n-th loop cycle"),
        "commands": Key(bool, False, "accept commands on exo/<id>/command (off by default)"),
        "foxglove": Key(bool, False, "serve the recording's channels live over Foxglove's WebSocket protocol"),
        "foxglove_host": Key(str, "127.0.0.1", "the live view's address (loopback by default)"),
        "foxglove_port": Key(int, 8765, "the live view's port (0: any free one)"),
    },
    "record": {
        "path": Key(str, "", "record the run to this .mcap file (empty: no recording)"),
        "queue": Key(int, 32, "frames in flight to the recorder; beyond, dropped and counted"),
    },
}


def load_config(path: str | Path) -> dict[str, Any]:
    """The validated configuration of a TOML file (defaults filled in)."""
    p = Path(path)
    src = str(p)
    try:
        raw = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError("(file)", "no such file", src) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("(syntax)", str(exc), src) from None
    return validate_config(raw, src)


def validate_config(raw: dict[str, Any], src: str) -> dict[str, Any]:
    """The validated configuration of parsed TOML ``raw`` (defaults filled in); ``src`` names it in errors."""
    known = set(SERVICE_KEYS) | {"camera", "imu", "motors"}
    for key in raw:
        if key not in known:
            raise ConfigError(key, f"unknown section (known: {', '.join(sorted(known))})", src)
    cfg: dict[str, Any] = {"source": src}
    for name, keys in SERVICE_KEYS.items():
        cfg[name] = _check(raw.get(name, {}), keys, src, name)
    for name in ("camera", "imu"):
        cfg[name] = section(raw.get(name, {}), name, src)
    motors = dict(raw.get("motors", {}))
    cfg["motors_raw"] = motors
    cfg["motors"] = section(motors, "motors", src)
    joints = motors.get("joints", {})
    names = ["left_hip", "left_knee", "right_hip", "right_knee"]
    missing = [n for n in names if n not in joints]
    if missing:
        raise ConfigError(f"motors.joints.{missing[0]}", "missing (the service drives all four joints)", src)
    cfg["joints"] = {n: joint(joints[n], n, src) for n in names}
    s = cfg["service"]
    if s["step_trigger"] not in ("auto", "command"):
        raise ConfigError("service.step_trigger", f"must be auto or command, got {s['step_trigger']!r}", src)
    if s["step_trigger"] == "command" and not (cfg["telemetry"]["enabled"] and cfg["telemetry"]["commands"]):
        raise ConfigError("service.step_trigger", "command needs telemetry.enabled and telemetry.commands = true",
                          src)
    if s["keep_cpu_awake"] and s["loop_cpu"] < 0:
        raise ConfigError("service.keep_cpu_awake", "needs service.loop_cpu: the CPU to keep awake", src)
    usable = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    for key in ("loop_cpu", "perception_cpu", "planner_cpu", "mocks_cpu"):
        cpu = s[key]
        if cpu < -1 or (cpu >= 0 and usable is not None and cpu not in usable):
            raise ConfigError(f"service.{key}", f"CPU {cpu} is not one this process may run on "
                                                f"(-1 for any, or one of {usable})", src)
    if s["worker_restarts"] < 0 or s["restart_backoff_s"] < 0:
        raise ConfigError("service.worker_restarts", "worker_restarts and restart_backoff_s must be >= 0", src)
    for key in ("max_joint_accel_rad_s2", "max_joint_jerk_rad_s3"):
        if not cfg["safety"][key] > 0:
            raise ConfigError(f"safety.{key}", f"must be > 0, got {cfg['safety'][key]}", src)
    if not 1 <= s["rt_priority"] <= 99:
        raise ConfigError("service.rt_priority", f"must be a SCHED_FIFO priority, 1..99, got {s['rt_priority']}", src)
    if not 0 <= s["perception_nice"] <= 19:
        raise ConfigError("service.perception_nice", f"must be 0..19, got {s['perception_nice']}", src)
    if not 1 <= cfg["safety"]["max_can_errors"] <= 1000:  # run.MAX_CAN_ERRORS: its window's length
        raise ConfigError("safety.max_can_errors", f"must be 1..1000, got {cfg['safety']['max_can_errors']}", src)
    if not 50 <= s["rate_hz"] <= 2000:
        raise ConfigError("service.rate_hz", f"must be 50..2000, got {s['rate_hz']}", src)
    for key in ("hip_limits_deg", "knee_limits_deg"):
        v = cfg["safety"][key]
        if len(v) != 2 or not all(isinstance(x, (int, float)) for x in v) or not v[0] < v[1]:
            raise ConfigError(f"safety.{key}", f"must be [low, high] degrees, got {v}", src)
    g = cfg["gait"]
    if not 0.1 <= g["speed"] <= 1.0:
        raise ConfigError("gait.speed", f"must be a fraction of the limits from 0.1 to 1.0, got {g['speed']}", src)
    for key in ("max_joint_speed_rad_s", "max_joint_accel_rad_s2", "max_joint_jerk_rad_s3", "clearance_mm"):
        if not g[key] > 0:
            raise ConfigError(f"gait.{key}", f"must be positive, got {g[key]}", src)
    rises = cfg["scene"]["rises_mm"]
    if rises and (len(rises) != cfg["scene"]["steps"] or
                  not all(isinstance(r, (int, float)) and not isinstance(r, bool) and r > 0 for r in rises)):
        raise ConfigError("scene.rises_mm", f"must be {cfg['scene']['steps']} positive rises (scene.steps), "
                                            f"got {rises}", src)
    height = cfg["camera"]["mount_height_mm"]
    if not 0 <= height <= 2500:
        raise ConfigError("camera.mount_height_mm", f"must be 0 (unknown) or the camera's height above the floor "
                                                    f"in mm, up to 2500; got {height}", src)
    if cfg["record"]["path"] and not cfg["record"]["path"].endswith(".mcap"):
        raise ConfigError("record.path", f"must name a .mcap file, got {cfg['record']['path']!r}", src)
    if not 0 <= cfg["telemetry"]["foxglove_port"] <= 65535:
        raise ConfigError("telemetry.foxglove_port", f"must be 0..65535, got {cfg['telemetry']['foxglove_port']}",
                          src)
    for key in ("listen", "connect"):
        for ep in cfg["telemetry"][key]:
            if not isinstance(ep, str) or "/" not in ep:
                raise ConfigError(f"telemetry.{key}", f"bad zenoh endpoint {ep!r}", src)
    return cfg
