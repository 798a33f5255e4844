"""Accuracy on the shared real clouds and on seeded synthetic scenes."""

import numpy as np
import pytest

from exo_service.perception.pipeline import measure_cloud, measure_depth
from exo_service.perception.synthetic import Pose, Scene, StereoCamera, render

Y_UP = np.array([0.0, 1.0, 0.0])


def test_real_clouds_beat_the_paper(real_clouds):
    assert len(real_clouds) == 4
    for name, pts in real_clouds.items():
        model = measure_cloud(pts, up_hint=Y_UP).model
        assert model.detected and model.direction == "ascending", name
        assert abs(model.rise_m * 1e3 - 115.0) <= 1.5, (name, model.rise_m)
        assert abs(model.run_m * 1e3 - 280.0) <= 3.0, (name, model.run_m)
        assert 0.0 < model.confidence <= 1.0


def test_real_clouds_with_the_imu_pitch(real_clouds):
    # The file name carries the pitch as set up by hand: close enough for the exact transform.
    for name, pts in real_clouds.items():
        pitch = np.deg2rad(float(name.rsplit("_", 1)[1]))
        model = measure_cloud(pts, up_hint=Y_UP, pitch_rad=pitch).model
        assert model.detected, name
        assert abs(model.rise_m * 1e3 - 115.0) <= 4.0, (name, model.rise_m)


@pytest.mark.parametrize("direction", ["ascending", "descending"])
@pytest.mark.parametrize("use_pitch", [True, False])
def test_synthetic_stairs(direction, use_pitch):
    scene = Scene(direction=direction, rise_m=0.16, run_m=0.29, first_step_m=0.7)
    pose = Pose(height_m=1.15, pitch_deg=42.0)
    frame = render(scene, pose, seed=7)
    m = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=np.deg2rad(42.0) if use_pitch else None)
    model = m.model
    assert model.detected and model.direction == direction
    assert abs(model.rise_m - 0.16) < 0.004
    assert abs(model.run_m - 0.29) < 0.008
    assert abs(model.distance_to_first_step_m - 0.7) < 0.03
    assert len(model.steps) >= 2


def test_yawed_and_rolled_camera():
    frame = render(Scene(rise_m=0.13, run_m=0.31, first_step_m=0.9), Pose(height_m=1.0, pitch_deg=38, roll_deg=4,
                                                                          yaw_deg=-13), seed=3)
    model = measure_depth(frame.depth_m, frame.intrinsics).model
    assert model.detected and model.direction == "ascending"
    assert abs(model.rise_m - 0.13) < 0.004 and abs(model.run_m - 0.31) < 0.008


@pytest.mark.parametrize("scene", [Scene(kind="flat"), Scene(kind="ramp", ramp_deg=6.0),
                                   Scene(kind="ramp", ramp_deg=-5), Scene(kind="clutter", seed=3),
                                   Scene(kind="clutter", seed=11)])
def test_no_stairs(scene):
    frame = render(scene, Pose(pitch_deg=40), seed=5)
    m = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=np.deg2rad(40))
    assert not m.model.detected, m.model.steps
    assert m.model.direction is None and m.model.rise_m is None and m.model.reason


def test_single_curb():
    frame = render(Scene(kind="curb", rise_m=0.12), Pose(pitch_deg=40), seed=2)
    model = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=np.deg2rad(40)).model
    assert model.detected and len(model.steps) == 1
    assert abs(model.rise_m - 0.12) < 0.004 and model.run_m is None


def test_yawed_curb_whose_platform_runs_out_of_view():
    # No riser plane: the axis comes from the treads' far edges, and the platform's is where the view ends.
    # Taken as an edge, it turned the axis 37 degrees and put the curb 85 mm too far.
    scene = Scene(kind="curb", rise_m=0.1075, first_step_m=0.691, width_m=1.0, walls=True, seed=45)
    pose = Pose(height_m=1.276, pitch_deg=50.8, roll_deg=1.0, yaw_deg=-12.8)
    frame = render(scene, pose, StereoCamera(sigma_d_px=0.1), seed=145)
    model = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=np.deg2rad(pose.pitch_deg),
                          camera_height_m=pose.height_m).model
    assert model.detected and len(model.steps) == 1 and not model.risers
    assert np.degrees(np.arctan2(abs(model.axis[1]), model.axis[0])) == pytest.approx(12.8, abs=2.0)
    assert abs(model.distance_to_first_step_m - 0.691) < 0.02


@pytest.mark.parametrize("seed", [12, 14, 32])
def test_first_rise_when_the_floor_is_a_strip(seed):
    # The demo's view: 0.35 m from the first riser, 1.1 m up, 52 degrees down. The floor is a 73 mm strip
    # whose plane the concave corner tilts by 4 degrees; these seeds had the first rise 5.2-5.8 mm short.
    frame = render(Scene(rise_m=0.15, run_m=0.28, steps=2, first_step_m=0.35), Pose(height_m=1.1, pitch_deg=52),
                   seed=seed)
    model = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=np.deg2rad(52), camera_height_m=1.1).model
    assert model.detected and abs(model.steps[0].rise_m - 0.15) < 0.002, [s.rise_m for s in model.steps]


def test_legs_in_view_are_not_steps():
    frame = render(Scene(legs=True), Pose(pitch_deg=55, height_m=1.2), seed=4)
    model = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=np.deg2rad(55)).model
    assert model.detected and abs(model.rise_m - 0.15) < 0.004 and abs(model.run_m - 0.28) < 0.008


@pytest.mark.parametrize("target_points", [1800, 1400])
def test_run_with_an_unseen_riser_does_not_follow_the_pixel_stride(target_points):
    # Looked down on at 52 degrees, the first riser is a single row of samples and no plane: the
    # run starts at a nosing placed between the treads' edges, not at the upper tread's edge alone
    # (251 mm at the stride of 1400 points, 276 mm at that of 1800).
    from exo_service.perception.depth import RegionOfInterest

    frame = render(Scene(rise_m=0.15, run_m=0.28, steps=2, first_step_m=0.35), Pose(height_m=1.1, pitch_deg=52),
                   seed=3)
    m = measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=np.deg2rad(52),
                      roi=RegionOfInterest(target_points=target_points))
    assert m.model.detected and abs(m.model.rise_m - 0.15) < 0.003
    assert abs(m.model.run_m - 0.28) < 0.004, m.model.steps
