"""Perception benchmark: accuracy and speed on the shared real clouds, full frames, a synthetic suite.

Run with one BLAS thread (``make bench`` sets it) so both versions use one core.
Speed is reported as a ratio against the straightforward version of the same
pipeline (region growing point by point, dense L0 solves at every step of the
schedule), measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from exo_service.perception.l0 import L0Params
from exo_service.perception.pipeline import PerceptionParams, measure_cloud, measure_depth
from exo_service.perception.synthetic import Pose, Scene, StereoCamera, near_edge_scenes, render, view_bottom_m

Y_UP = np.array([0.0, 1.0, 0.0])
REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


def _median_ms(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return float(np.median(times))


def real_clouds(repeat: int, baseline: bool) -> dict:
    from scipy.io import loadmat

    files = sorted(REAL.glob("P_present_*.mat"))
    if not files:
        print(f"no real clouds in {REAL}", file=sys.stderr)
        return {}
    rows = []
    # The reference implementation's continuation: beta by x1.2, lambda by x1.5 to 1e4.
    reference_schedule = PerceptionParams(l0=L0Params(beta_rate=1.2, lambda_rate=1.5, lambda_max=1e4))
    clouds = [(f, loadmat(f)["P_present"] / 1000.0) for f in files]
    # Every fast timing first: the dense baseline churns through gigabytes and would
    # leave the caches and the clock of the next fast run in a worse state.
    for f, pts in clouds:
        measure_cloud(pts, up_hint=Y_UP)  # warm-up (numba, caches)
        m = measure_cloud(pts, up_hint=Y_UP)
        ref = measure_cloud(pts, up_hint=Y_UP, params=reference_schedule).model
        rows.append({"file": f.stem, "h_mm": m.model.rise_m * 1e3, "w_mm": m.model.run_m * 1e3,
                     "h_err_mm": m.model.rise_m * 1e3 - 115.0, "w_err_mm": m.model.run_m * 1e3 - 280.0,
                     "h_err_reference_schedule_mm": ref.rise_m * 1e3 - 115.0,
                     "w_err_reference_schedule_mm": ref.run_m * 1e3 - 280.0,
                     "fast_ms": _median_ms(lambda p=pts: measure_cloud(p, up_hint=Y_UP), repeat),
                     "fast_reference_schedule_ms": _median_ms(
                         lambda p=pts: measure_cloud(p, up_hint=Y_UP, params=reference_schedule), repeat),
                     "solves": m.l0_solves, "stages_ms": m.timing_ms})
    if baseline:
        for row, (_, pts) in zip(rows, clouds):
            # Warm like the fast version (one run first), and a median of three: it was timed once, cold.
            b = measure_cloud(pts, up_hint=Y_UP, reference=True, params=reference_schedule)
            row["baseline_ms"] = _median_ms(
                lambda p=pts: measure_cloud(p, up_hint=Y_UP, reference=True, params=reference_schedule), 3)
            row["baseline_h_err_mm"] = b.model.rise_m * 1e3 - 115.0
            row["baseline_w_err_mm"] = b.model.run_m * 1e3 - 280.0
    return {"rows": rows}


def solver_comparison(repeat: int) -> dict:
    """The L0 systems of the real clouds and of four full frames, solved by the solver in use (SciPy's
    LAPACK wrappers dpbtrf / dpbtrs per block) and by a banded Cholesky compiled by numba
    (benchmarks/banded_numba.py): time per input (median of ``repeat``) and the largest difference."""
    import banded_numba  # beside this script
    from scipy.io import loadmat

    from exo_service.perception import banded, l0

    used, system = banded.shifted_banded_solve, banded.BandedSystem
    out = {}
    inputs = {"real clouds": [loadmat(f)["P_present"] / 1000.0 for f in sorted(REAL.glob("P_present_*.mat"))],
              "full frames": [render(Scene(direction=d, walls=True), Pose(height_m=1.1, pitch_deg=p), seed=i)
                              for i, (d, p) in enumerate([("ascending", 35), ("descending", 38),
                                                          ("ascending", 44), ("descending", 47)])]}
    for name, items in inputs.items():
        systems = []

        class Spy(system):
            """The systems the pipeline solves, kept to solve again with each solver."""

            def __init__(self, *args):
                super().__init__(*args)
                self.args = args

            def solve(self, s, rhs, systems=systems):
                systems.append((*self.args, s, np.array(rhs)))
                return super().solve(s, rhs)

        l0.BandedSystem = Spy
        try:
            for it in items:
                if name == "real clouds":
                    measure_cloud(it, up_hint=Y_UP)
                else:
                    measure_depth(it.depth_m, it.intrinsics, pitch_rad=np.deg2rad(it.pose.pitch_deg))
        finally:
            l0.BandedSystem = system
        if not systems:
            continue
        diff = max(float(np.abs(used(*a) - banded_numba.solve(*a)).max()) for a in systems)
        scipy_ms = _median_ms(lambda s=systems: [used(*a) for a in s], repeat) / len(items)
        numba_ms = _median_ms(lambda s=systems: [banded_numba.solve(*a) for a in s], repeat) / len(items)
        out[name] = {"solves_each": len(systems) / len(items), "scipy_ms_each": scipy_ms, "numba_ms_each": numba_ms,
                     "max_abs_diff": diff}
    return out


def full_frames(repeat: int) -> dict:
    frame = render(Scene(rise_m=0.15, run_m=0.28, walls=True), Pose(height_m=1.1, pitch_deg=40.0), seed=1)
    pitch = np.deg2rad(40.0)
    measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=pitch)
    m = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=pitch)
    ms = _median_ms(lambda: measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=pitch), repeat)
    return {"median_ms": ms, "h_err_mm": (m.model.rise_m - 0.15) * 1e3, "w_err_mm": (m.model.run_m - 0.28) * 1e3,
            "points": len(m.points), "shape": list(frame.depth_m.shape)}


def suite_scenes(count: int, seed: int = 2026) -> list[tuple[Scene, Pose, StereoCamera]]:
    """Seeded scenes: stairs over the ranges of the issue, both directions, and flat, ramp, curb."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        sigma = float(rng.choice([0.05, 0.1, 0.2]))
        cam = StereoCamera(sigma_d_px=sigma)
        pose = Pose(height_m=rng.uniform(0.95, 1.3), pitch_deg=rng.uniform(20, 55), roll_deg=rng.uniform(-5, 5),
                    yaw_deg=rng.uniform(-15, 15))
        # The first step starts beyond where the bottom of the image meets the floor, so it is in view.
        nearest = view_bottom_m(pose) + 0.08
        kind = ["stairs"] * 8 + ["flat", "ramp"]
        kind = kind[i % len(kind)] if i < count - 4 else "curb"
        scene = Scene(kind=kind, direction="ascending" if i % 2 == 0 else "descending",
                      rise_m=rng.uniform(0.10, 0.19), run_m=rng.uniform(0.24, 0.34), steps=int(rng.integers(3, 6)),
                      width_m=rng.uniform(0.9, 1.6), first_step_m=nearest + rng.uniform(0.0, 0.35),
                      ramp_deg=float(rng.choice([-7.0, -5.0, 5.0, 7.0])), seed=i)
        out.append((scene, pose, cam))
    return out


def synthetic_suite(count: int, use_pitch: bool, seed: int) -> dict:
    rows = []
    for i, (scene, pose, cam) in enumerate(suite_scenes(count, seed)):
        frame = render(scene, pose, cam, seed=100 + i)
        pitch = np.deg2rad(pose.pitch_deg) if use_pitch else None
        m = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=pitch, camera_height_m=pose.height_m)
        model = m.model
        row = {"kind": scene.kind, "direction": scene.direction if scene.kind == "stairs" else None,
               "sigma_d": cam.sigma_d_px, "truth_rise_mm": scene.rise_m * 1e3, "truth_run_mm": scene.run_m * 1e3,
               "detected": model.detected, "found_direction": model.direction, "ms": m.timing_ms["total"],
               "h_err_mm": None if model.rise_m is None else (model.rise_m - scene.rise_m) * 1e3,
               "w_err_mm": None if model.run_m is None else (model.run_m - scene.run_m) * 1e3,
               "d_err_mm": None if model.distance_to_first_step_m is None else
               (model.distance_to_first_step_m - scene.first_step_m) * 1e3,
               "pose": [pose.height_m, pose.pitch_deg, pose.roll_deg, pose.yaw_deg]}
        rows.append(row)
    return {"rows": rows, "summary": summarise(rows)}


def _step_errors_mm(model, scene: Scene) -> list[float]:
    """|error| of every rise and run the model keeps (not withheld), against the scene's own steps."""
    rises = scene.step_rises_m()
    errs = []
    for i, st in enumerate(model.steps):
        if st.withheld:
            continue
        if st.rise_m is not None:
            errs.append(abs(st.rise_m - (rises[i] if i < len(rises) and not st.split else scene.rise_m)) * 1e3)
        if st.run_m is not None:
            errs.append(abs(st.run_m - scene.run_m) * 1e3)
    return errs


def calibration(count: int, seed: int) -> dict:
    """What confidence means: per threshold, the staircases reported at or above it and how many had a
    step more than 5 mm off (both with and without the pitch)."""
    found = []
    for i, (scene, pose, cam) in enumerate(suite_scenes(count, seed)):
        if scene.kind != "stairs":
            continue
        frame = render(scene, pose, cam, seed=100 + i)
        for pitch in (np.deg2rad(pose.pitch_deg), None):
            model = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=pitch,
                                  camera_height_m=pose.height_m).model
            if model.detected:
                found.append((model.confidence, max(_step_errors_mm(model, scene), default=0.0)))
    out = {"seed": seed, "staircases_found": len(found), "thresholds": {}}
    for th in (0.25, 0.5, 0.75):
        sel = [e for c, e in found if c >= th]
        out["thresholds"][str(th)] = {"reported": len(sel), "with_a_step_over_5mm": sum(e > 5.0 for e in sel),
                                      "max_step_err_mm": max(sel, default=None)}
    return out


def unorganized(count: int, seed: int) -> dict:
    """The suite's stair frames again as full-resolution unorganized clouds (shuffled): the same answers?"""
    from exo_service.perception.depth import depth_to_points

    rows = []
    rng = np.random.default_rng(seed)
    for i, (scene, pose, cam) in enumerate(suite_scenes(count, seed)):
        if scene.kind != "stairs":
            continue
        frame = render(scene, pose, cam, seed=100 + i)
        pitch = np.deg2rad(pose.pitch_deg)
        image = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=pitch, camera_height_m=pose.height_m)
        pts = rng.permutation(depth_to_points(frame.depth_m, frame.intrinsics))
        t = time.perf_counter()
        cloud = measure_cloud(pts, pitch_rad=pitch, camera_height_m=pose.height_m)
        rows.append({"points": len(pts), "ms": (time.perf_counter() - t) * 1e3,
                     "image": image.model.detected, "cloud": cloud.model.detected,
                     "d_rise_mm": None if None in (image.model.rise_m, cloud.model.rise_m) else
                     abs(image.model.rise_m - cloud.model.rise_m) * 1e3,
                     "d_run_mm": None if None in (image.model.run_m, cloud.model.run_m) else
                     abs(image.model.run_m - cloud.model.run_m) * 1e3})
    d_rise = [r["d_rise_mm"] for r in rows if r["d_rise_mm"] is not None]
    d_run = [r["d_run_mm"] for r in rows if r["d_run_mm"] is not None]
    return {"seed": seed, "stair_frames": len(rows), "found_as_image": sum(r["image"] for r in rows),
            "found_as_cloud": sum(r["cloud"] for r in rows),
            "median_points": float(np.median([r["points"] for r in rows])),
            "median_cloud_ms": float(np.median([r["ms"] for r in rows])),
            "median_rise_diff_mm": float(np.median(d_rise)) if d_rise else None,
            "max_rise_diff_mm": max(d_rise, default=None),
            "median_run_diff_mm": float(np.median(d_run)) if d_run else None,
            "max_run_diff_mm": max(d_run, default=None)}


def near_suite(count: int, seed: int = 7) -> dict:
    """Stairs whose first edge is near the bottom of the image (2 cm below it to 12 cm beyond), as a wearer
    standing close sees them: is the first step found the first one? With the camera's height and without."""
    out = {"scenes": count}
    tallies = {True: {"right": 0, "unknown": 0, "wrong": 0, "rise_errs": []},
               False: {"right": 0, "unknown": 0, "wrong": 0, "rise_errs": []}}
    for i, (scene, pose) in enumerate(near_edge_scenes(count, seed)):
        frame = render(scene, pose, seed=200 + i)
        for known, t in tallies.items():
            model = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=np.deg2rad(pose.pitch_deg),
                                  camera_height_m=pose.height_m if known else None).model
            d = model.distance_to_first_step_m
            if not model.detected or d is None:
                t["unknown"] += 1
            elif abs(d - scene.first_step_m) > 0.05:
                t["wrong"] += 1
            else:
                t["right"] += 1
                t["rise_errs"] += [abs(st.rise_m - scene.rise_m) * 1e3 for st in model.steps if st.rise_m is not None]
    for known, t in tallies.items():
        errs = t.pop("rise_errs")
        t["mean_abs_rise_err_mm"] = float(np.mean(errs)) if errs else None
        t["max_abs_rise_err_mm"] = float(np.max(errs)) if errs else None
        out["with_camera_height" if known else "without_camera_height"] = t
    return out


def summarise(rows: list[dict]) -> dict:
    stairs = [r for r in rows if r["kind"] in ("stairs", "curb")]
    nostairs = [r for r in rows if r["kind"] in ("flat", "ramp")]
    found = [r for r in stairs if r["detected"] and r["h_err_mm"] is not None]
    h = [abs(r["h_err_mm"]) for r in found]
    d = [abs(r["d_err_mm"]) for r in found if r["d_err_mm"] is not None]
    w = [abs(r["w_err_mm"]) for r in found if r["w_err_mm"] is not None]
    groups = {}
    for r in rows:
        if r["kind"] != "stairs":
            continue
        key = f"{r['direction']} sigma_d={r['sigma_d']}"
        g = groups.setdefault(key, {"scenes": 0, "found": 0, "h": [], "w": []})
        g["scenes"] += 1
        if r["detected"] and r["found_direction"] == r["direction"]:
            g["found"] += 1
            g["h"].append(abs(r["h_err_mm"]))
            if r["w_err_mm"] is not None:
                g["w"].append(abs(r["w_err_mm"]))
    return {
        "stair_scenes": len(stairs), "found": len(found), "found_rate": len(found) / max(len(stairs), 1),
        "right_direction": sum(r["found_direction"] == (r["direction"] or "ascending") for r in found),
        "no_stair_scenes": len(nostairs), "false_detections": sum(r["detected"] for r in nostairs),
        "mean_abs_h_err_mm": float(np.mean(h)) if h else None, "mean_abs_w_err_mm": float(np.mean(w)) if w else None,
        "max_abs_h_err_mm": float(np.max(h)) if h else None, "max_abs_w_err_mm": float(np.max(w)) if w else None,
        "median_abs_d_err_mm": float(np.median(d)) if d else None, "max_abs_d_err_mm": float(np.max(d)) if d else None,
        "first_step_unknown": len(found) - len(d),
        "median_ms": float(np.median([r["ms"] for r in rows])),
        "by_group": {k: {"scenes": g["scenes"], "found": g["found"],
                         "mean_abs_h_err_mm": float(np.mean(g["h"])) if g["h"] else None,
                         "mean_abs_w_err_mm": float(np.mean(g["w"])) if g["w"] else None}
                     for k, g in sorted(groups.items())},
    }


def _fmt(v, spec="{:.2f}") -> str:
    return "-" if v is None else spec.format(v)


def report(results: dict) -> str:
    out = []
    real = results.get("real", {}).get("rows", [])
    if real:
        out.append("## Shared real clouds (115 x 280 mm)\n")
        out.append("| file | h mm | w mm | h err | w err | solves | fast ms | baseline ms | ratio (same schedule) |")
        out.append("|---|---|---|---|---|---|---|---|---|")
        for r in real:
            ratio = r["baseline_ms"] / r["fast_reference_schedule_ms"] if "baseline_ms" in r else None
            out.append(f"| {r['file']} | {r['h_mm']:.1f} | {r['w_mm']:.1f} | {r['h_err_mm']:+.1f} | "
                       f"{r['w_err_mm']:+.1f} | {r['solves']} | {r['fast_ms']:.2f} | "
                       f"{_fmt(r.get('baseline_ms'), '{:.0f}')} | {_fmt(ratio, '{:.0f}x')} |")
        h = [abs(r["h_err_mm"]) for r in real]
        w = [abs(r["w_err_mm"]) for r in real]
        out.append(f"\nmean |h err| {np.mean(h):.2f} mm (max {np.max(h):.2f}); mean |w err| {np.mean(w):.2f} mm "
                   f"(max {np.max(w):.2f}); median {np.median([r['fast_ms'] for r in real]):.2f} ms per cloud")
        out.append(f"reference schedule (beta x1.2, lambda x1.5 to 1e4): median "
                   f"{np.median([r['fast_reference_schedule_ms'] for r in real]):.2f} ms, "
                   f"max |h err| {max(abs(r['h_err_reference_schedule_mm']) for r in real):.2f}, "
                   f"max |w err| {max(abs(r['w_err_reference_schedule_mm']) for r in real):.2f} mm")
        if "baseline_ms" in real[0]:
            ratios = [r["baseline_ms"] / r["fast_reference_schedule_ms"] for r in real]
            out.append(f"baseline (loop growing, dense L0 every step of the reference schedule) vs fast with the same "
                       f"schedule: median ratio {np.median(ratios):.0f}x")
    for name, sc in results.get("solver", {}).items():
        out.append(f"\nL0 solver on the {name}' systems ({sc['solves_each']:.0f} solves each): SciPy's "
                   f"LAPACK wrappers dpbtrf + dpbtrs (in use) {sc['scipy_ms_each']:.2f} ms each, a banded "
                   f"Cholesky compiled by numba {sc['numba_ms_each']:.2f} ms "
                   f"({sc['numba_ms_each'] / sc['scipy_ms_each']:.2f}x); largest difference {sc['max_abs_diff']:.1e}")
    ff = results.get("full_frame")
    if ff:
        out.append(f"\n## Full {ff['shape'][1]}x{ff['shape'][0]} frame, stairs and walls\n")
        out.append(f"median {ff['median_ms']:.1f} ms end to end ({ff['points']} points after decimation); "
                   f"h err {ff['h_err_mm']:+.1f} mm, w err {ff['w_err_mm']:+.1f} mm")
    for key, label in (("suite_pitch", "with IMU pitch"), ("suite_no_pitch", "up from the data (no pitch)")):
        suite = results.get(key)
        if not suite:
            continue
        s = suite["summary"]
        out.append(f"\n## Synthetic suite, {label}: {len(suite['rows'])} scenes\n")
        out.append(f"stairs found {s['found']}/{s['stair_scenes']} ({100 * s['found_rate']:.0f} %), right direction "
                   f"{s['right_direction']}; false detections on flat/ramp {s['false_detections']}/"
                   f"{s['no_stair_scenes']}; mean |h err| {_fmt(s['mean_abs_h_err_mm'])} mm (max "
                   f"{_fmt(s['max_abs_h_err_mm'])}), mean |w err| {_fmt(s['mean_abs_w_err_mm'])} mm (max "
                   f"{_fmt(s['max_abs_w_err_mm'])}); distance to the first step: median |err| "
                   f"{_fmt(s['median_abs_d_err_mm'])} mm (max {_fmt(s['max_abs_d_err_mm'])}), unknown in "
                   f"{s['first_step_unknown']}; median {s['median_ms']:.1f} ms per frame\n")
        out.append("| direction, noise | scenes | found | mean abs h err mm | mean abs w err mm |")
        out.append("|---|---|---|---|---|")
        for k, g in s["by_group"].items():
            out.append(f"| {k} | {g['scenes']} | {g['found']} | {_fmt(g['mean_abs_h_err_mm'])} | "
                       f"{_fmt(g['mean_abs_w_err_mm'])} |")
    cal = results.get("calibration")
    if cal:
        out.append(f"\n## What confidence means (seed {cal['seed']}, {cal['staircases_found']} staircases found, "
                   "with and without pitch)\n")
        out.append("| confidence at least | staircases reported | with a step > 5 mm off | largest step error mm |")
        out.append("|---|---|---|---|")
        for th, t in cal["thresholds"].items():
            worst = _fmt(t["max_step_err_mm"], "{:.1f}")
            out.append(f"| {th} | {t['reported']} | {t['with_a_step_over_5mm']} | {worst} |")
    un = results.get("unorganized")
    if un:
        out.append(f"\n## The same stair frames as unorganized clouds (seed {un['seed']}, median "
                   f"{un['median_points']:.0f} points)\n")
        out.append(f"found {un['found_as_cloud']}/{un['stair_frames']} as clouds, {un['found_as_image']} as depth "
                   f"images; |rise difference| median {_fmt(un['median_rise_diff_mm'])} mm (max "
                   f"{_fmt(un['max_rise_diff_mm'])}), |run difference| median {_fmt(un['median_run_diff_mm'])} mm "
                   f"(max {_fmt(un['max_run_diff_mm'])}); median {un['median_cloud_ms']:.0f} ms per cloud in process")
    near = results.get("near")
    if near:
        out.append(f"\n## The first edge near the bottom of the image: {near['scenes']} scenes (IMU pitch)\n")
        out.append("| camera height | first step right | unknown (no distance) | WRONG (the second taken for it) | "
                   "mean abs rise err mm (max) |")
        out.append("|---|---|---|---|---|")
        for key, label in (("with_camera_height", "given"), ("without_camera_height", "not given (baseline)")):
            t = near[key]
            out.append(f"| {label} | {t['right']} | {t['unknown']} | {t['wrong']} | "
                       f"{_fmt(t['mean_abs_rise_err_mm'])} ({_fmt(t['max_abs_rise_err_mm'])}) |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--scenes", type=int, default=48)
    ap.add_argument("--near-scenes", type=int, default=40)
    ap.add_argument("--no-baseline", action="store_true", help="skip the slow dense baseline")
    ap.add_argument("--seed", type=int, default=31337,
                    help="suite seed; 2026, 77 and 5150 were tuned on, so the default is one never tuned on")
    ap.add_argument("--out", default="out/bench_perception.json")
    args = ap.parse_args(argv)
    results = {"real": real_clouds(args.repeat, not args.no_baseline), "solver": solver_comparison(args.repeat),
               "full_frame": full_frames(args.repeat),
               "suite_pitch": synthetic_suite(args.scenes, True, args.seed),
               "suite_no_pitch": synthetic_suite(args.scenes, False, args.seed),
               "calibration": calibration(args.scenes, args.seed), "unorganized": unorganized(args.scenes, args.seed),
               "near": near_suite(args.near_scenes)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1, default=float))
    text = report(results)
    print(text)
    from docs_section import write_section  # beside this script

    write_section("perception", text)  # its section of docs/benchmarks.md
    return 0


if __name__ == "__main__":
    sys.exit(main())
