"""Bad inputs: one-line errors naming the file, exit status 2, the other files still measured."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from exo_service.cli.stairs import main
from exo_service.perception.inputs import InputError, load, save_depth_png
from exo_service.perception.synthetic import Pose, Scene, render


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    import open3d as o3d

    d = tmp_path_factory.mktemp("inputs")
    frame = render(Scene(), Pose(), seed=1)
    save_depth_png(d / "frame.png", frame.depth_m, frame.intrinsics)
    np.save(d / "frame_depth.npy", np.round(frame.depth_m * 1000.0))
    (d / "frame_depth.json").write_text((d / "frame.json").read_text())
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.random.default_rng(0).uniform(0, 1, (200, 3)))
    o3d.io.write_point_cloud(str(d / "ok.ply"), pc)
    o3d.io.write_point_cloud(str(d / "ok.pcd"), pc)
    (d / "truncated.ply").write_bytes((d / "ok.ply").read_bytes()[:400])
    (d / "truncated.pcd").write_bytes((d / "ok.pcd").read_bytes()[:400])
    (d / "empty.ply").write_bytes(b"")
    (d / "garbage.pcd").write_text("this is not a point cloud\n")
    np.save(d / "nan.npy", np.full((50, 3), np.nan))
    np.save(d / "cube.npy", np.zeros((3, 3, 3)))
    (d / "truncated.npy").write_bytes((d / "nan.npy").read_bytes()[:90])
    (d / "notes.txt").write_text("hello")
    (d / "fake.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    (d / "nodepth.png").write_bytes((d / "frame.png").read_bytes())
    return d


@pytest.mark.parametrize("name, problem", [
    ("missing.ply", "no such file"), ("empty.ply", "empty file"), ("garbage.pcd", "not a PCD file"),
    ("truncated.ply", "corrupt or truncated"), ("truncated.pcd", "truncated"),
    ("nan.npy", "only NaN"), ("cube.npy", "shape (3, 3, 3)"), ("truncated.npy", "corrupt or truncated"),
    ("notes.txt", "unknown file type"), ("fake.png", "corrupt or truncated"),
    ("nodepth.png", "needs intrinsics"),
])
def test_bad_files_name_the_problem(files, name, problem):
    with pytest.raises(InputError) as err:
        load(files / name)
    assert str(files / name) in str(err.value) and problem in str(err.value)
    assert "\n" not in str(err.value)


def test_good_files_load(files):
    assert load(files / "ok.ply").points.shape == (200, 3)
    assert load(files / "ok.pcd", units="mm").points.max() <= 1e-3
    depth = load(files / "frame.png")
    assert depth.kind == "depth" and depth.intrinsics.width == 640
    assert load(files / "frame_depth.npy").kind == "depth"


def test_batch_json_lines_in_order_with_errors(files, capsys):
    args = ["measure", "--json", str(files / "frame.png"), str(files / "missing.ply"), str(files / "nan.npy"),
            str(files / "frame_depth.npy")]
    assert main(args) == 2
    out, err = capsys.readouterr()
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["file"] for r in rows] == args[2:]
    assert rows[0]["detected"] and rows[0]["direction"] == "ascending" and rows[3]["detected"]
    assert abs(rows[0]["riser_height_mm"] - 150) < 4 and abs(rows[0]["tread_depth_mm"] - 280) < 8
    assert rows[1]["error"] and rows[2]["error"] and rows[1]["riser_height_mm"] is None
    for key in ("steps", "distance_to_first_step_mm", "confidence", "timing_ms"):
        assert key in rows[0]
    assert "total" in rows[0]["timing_ms"] and "l0" in rows[0]["timing_ms"]
    assert "missing.ply: no such file" in err and "Traceback" not in err


def test_cli_process_never_prints_a_traceback(files, tmp_path):
    plot = tmp_path / "p.png"
    res = subprocess.run([sys.executable, "-m", "exo_service.cli.stairs", "measure", str(files / "truncated.ply"),
                          str(files / "frame.png"), "--plot", str(plot)], capture_output=True, text=True)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr and "truncated.ply" in res.stderr
    assert "ascending" in res.stdout and "error" in res.stdout
    assert (tmp_path / "p-frame.png").exists()


def test_bad_options_exit_2(files, capsys):
    assert main(["measure", "--up", "sideways", str(files / "frame.png")]) == 2
    assert "bad axis" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["measure", "--units", "inch", str(files / "frame.png")])
    assert e.value.code == 2


def test_cli_sets_one_blas_thread_before_numpy_unless_the_user_chose():
    # The package sets them on import, before anything has loaded numpy.
    code = ("import os, sys, exo_service.cli; "
            "print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'], 'numpy' in sys.modules)")
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == ["1", "1", "False"]
    env["OPENBLAS_NUM_THREADS"] = "2"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split()[0] == "2"
