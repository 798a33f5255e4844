"""The first step found is the first step: near the bottom of the view, or else no distance."""

import numpy as np
import pytest

from exo_service.perception.pipeline import PerceptionParams, drop_off_plane, measure_depth
from exo_service.perception.synthetic import Pose, Scene, near_edge_scenes, render, view_bottom_m


def _measure(scene: Scene, pose: Pose, seed: int = 0, height: bool = True, params=PerceptionParams()):
    frame = render(scene, pose, seed=seed)
    return measure_depth(frame.depth_m, frame.intrinsics, pitch_rad=np.deg2rad(pose.pitch_deg), params=params,
                         camera_height_m=pose.height_m if height else None).model


@pytest.mark.parametrize("steps", [2, 3, 4])
def test_a_first_riser_too_thin_for_a_plane_still_starts_the_staircase(steps):
    # At 0.35 m from a camera 1.1 m up looking 52 degrees down the first riser is two rows of
    # samples; with more steps in view the chain of risers began at the second (630 mm away).
    model = _measure(Scene(rise_m=0.15, run_m=0.28, steps=steps, first_step_m=0.35), Pose(1.1, 52.0))
    assert model.detected
    assert model.distance_to_first_step_m == pytest.approx(0.35, abs=0.01)
    assert len(model.steps) >= 2 and abs(model.steps[0].rise_m - 0.15) <= 0.003


def test_a_descent_whose_edge_is_below_the_image_has_no_distance():
    pose = Pose(1.1, 48.0)
    scene = Scene(direction="descending", rise_m=0.15, run_m=0.28, steps=3, first_step_m=view_bottom_m(pose) - 0.02)
    model = _measure(scene, pose)
    # The first tread seen is taken for the floor without the camera's height: the step found is the second.
    blind = _measure(scene, pose, height=False)
    assert blind.distance_to_first_step_m > scene.first_step_m + 0.2
    assert model.detected and model.direction == "descending"
    assert model.distance_to_first_step_m is None
    assert "first step is not in view" in model.reason and "below the floor" in model.reason
    assert model.steps  # what was seen is still reported


def test_near_stairs_never_give_the_second_step_for_the_first():
    known = 0
    for i, (scene, pose) in enumerate(near_edge_scenes(16)):
        model = _measure(scene, pose, seed=200 + i)
        assert model.detected, i
        if model.distance_to_first_step_m is not None:
            known += 1
            assert abs(model.distance_to_first_step_m - scene.first_step_m) < 0.05, i
            assert all(abs(s.rise_m - scene.rise_m) < 0.004 for s in model.steps if s.rise_m is not None), i
    assert known >= 10  # unknown is the safe answer, not the usual one


def test_a_floor_meeting_a_riser_is_measured_flat():
    # The last samples of the floor straddle the riser; their leaning normals, averaged by L0 into the whole
    # region's, tilted the floor by 2.7 degrees and took 9 mm off every rise.
    scene, pose = Scene(rise_m=0.15, run_m=0.28, steps=3, first_step_m=0.45), Pose(1.1, 52.0)
    kept = _measure(scene, pose, params=PerceptionParams(off_plane_mads=0.0))
    assert max(abs(s.rise_m - 0.15) for s in kept.steps) > 0.006  # the flaw this guards against
    model = _measure(scene, pose)
    assert max(abs(s.rise_m - 0.15) for s in model.steps) < 0.003


def test_off_plane_samples_leave_their_region():
    rng = np.random.default_rng(0)
    flat = np.column_stack([rng.uniform(0, 1, 200), rng.uniform(0, 1, 200), rng.normal(0, 0.001, 200)])
    flat[:10, 2] += 0.02
    labels = drop_off_plane(flat, np.zeros(200, dtype=np.int64), 5.0)
    assert (labels[:10] == -1).all() and (labels[10:] == 0).sum() >= 185


def test_per_step_rises_of_an_uneven_staircase():
    rises = (0.15, 0.15, 0.18, 0.15)
    model = _measure(Scene(rises_m=rises, run_m=0.28, steps=4, first_step_m=0.6), Pose(1.1, 40.0))
    assert model.distance_to_first_step_m == pytest.approx(0.6, abs=0.01)
    measured = [s.rise_m for s in model.steps]
    assert len(measured) == 4 and np.allclose(measured, rises, atol=0.003)
