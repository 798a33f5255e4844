"""Service benchmark: the 500 Hz loop for 60 s with perception on every frame of a 30 fps camera.

The frames are rendered before the run and replayed at 30 fps (the replay driver):
rendering them live would take most of a core by itself. The motors and the IMU
are the mocks of config/mock.toml; the loop's CPU is kept awake (rtloop.KeepAwake).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

import numpy as np

from exo_service.perception.inputs import save_depth_png
from exo_service.perception.synthetic import Pose, Scene, render
from exo_service.service.config import ConfigError, validate_config
from exo_service.service.run import ExoService

REPO = Path(__file__).resolve().parents[1]


def steal_ticks() -> dict[str, int]:
    """Per CPU, the time the hypervisor ran something else while this vCPU wanted to run (USER_HZ ticks)."""
    out = {}
    for line in Path("/proc/stat").read_text().splitlines():
        f = line.split()
        if f[0].startswith("cpu") and f[0] != "cpu" and len(f) > 8:
            out[f[0]] = int(f[8])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--frames", type=int, default=30, help="distinct frames (noise seeds) to cycle")
    ap.add_argument("--out", default="out/bench_service.json")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a config key (a TOML value), e.g. service.perception_cpu=1")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp())
    files = []
    for i in range(args.frames):
        frame = render(Scene(rise_m=0.15, run_m=0.28, steps=2, first_step_m=0.35), Pose(height_m=1.1, pitch_deg=52),
                       seed=i)
        save_depth_png(tmp / f"f{i:03d}.png", frame.depth_m, frame.intrinsics)
        files.append(str(tmp / f"f{i:03d}.png"))
    raw = tomllib.loads((REPO / "config" / "mock.toml").read_text())
    raw["camera"] = {"driver": "replay", "fps": 30, "loop": True, "files": files}
    raw["telemetry"]["listen"] = ["tcp/127.0.0.1:17449"]
    # With a replayed camera, keeping the loop's CPU awake did not add to the time stolen from CPU 0
    # (30 ms in 30 s either way); config/mock.toml says why the demo, rendering live, does without.
    raw["service"]["keep_cpu_awake"] = True
    for item in args.set:
        key, _, value = item.partition("=")
        section, _, name = key.partition(".")
        if not name or not value:
            ap.error(f"--set {item!r}: expected SECTION.KEY=VALUE")
        raw.setdefault(section, {})[name] = tomllib.loads(f"v = {value}")["v"]
    try:
        cfg = validate_config(raw, "config/mock.toml with the bench's changes")
    except ConfigError as exc:
        ap.error(str(exc))
    svc = ExoService(cfg)
    try:
        svc.start()
        steal0 = steal_ticks()
        s = svc.run(args.seconds)
        steal = {k: (v - steal0.get(k, 0)) * 10 for k, v in steal_ticks().items()}  # ms at USER_HZ 100
    finally:
        svc.stop()
    lat = np.array(svc.perception_latency_ms)
    result = {k: s[k] for k in ("run_s", "loop_rate_hz", "jitter_p50_ms", "jitter_p99_ms", "jitter_p999_ms",
                                "overruns", "missed_deadlines", "missed_fraction", "frame_to_plan_ms",
                                "frames_measured", "state", "steps_climbed")}
    result["frames_offered"] = int(args.seconds * 30)
    result["perception_latency_ms_p50"] = float(np.median(lat)) if len(lat) else None
    result["perception_latency_ms_p99"] = float(np.percentile(lat, 99)) if len(lat) else None
    result["realtime"] = s["realtime"]
    result["steal_ms"] = steal
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1, default=float))
    print(f"## Service: {args.seconds:.0f} s at 500 Hz, perception on a 30 fps camera\n")
    print("| p50 period err ms | p99 | p99.9 | overruns | missed | frames measured | frame-to-plan ms |")
    print("|---|---|---|---|---|---|---|")
    print(f"| {result['jitter_p50_ms']:.3f} | {result['jitter_p99_ms']:.3f} | {result['jitter_p999_ms']:.3f} | "
          f"{result['overruns']} | {100 * result['missed_fraction']:.3f} % | {result['frames_measured']} / "
          f"{result['frames_offered']} | {result['frame_to_plan_ms'] or float('nan'):.1f} |")
    print(f"\nperception latency p50 {result['perception_latency_ms_p50']:.1f} ms, p99 "
          f"{result['perception_latency_ms_p99']:.1f} ms; {result['state']}, {result['steps_climbed']} steps; "
          f"{'; '.join(s['realtime'])}")
    print(f"time stolen by the hypervisor during the run (ms): {steal}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
