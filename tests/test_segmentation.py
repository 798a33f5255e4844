"""k-NN, normals and region growing against straightforward references."""

import numpy as np
from scipy.spatial import cKDTree

from exo_service.perception.normals import knn, pca_normals, pca_normals_curvature
from exo_service.perception.regions import grow_regions, grow_regions_loop


def test_grid_knn_equals_kd_tree(rng):
    for pts in (rng.normal(size=(3000, 3)), rng.uniform(0, 1, (500, 3)) * [2.0, 0.1, 1.0]):
        dist, idx = knn(pts, 9)
        ref, _ = cKDTree(pts).query(pts, k=9)
        assert np.allclose(dist, ref)
        assert (idx[:, 0] == np.arange(len(pts))).all()
        assert np.allclose(np.linalg.norm(pts[idx] - pts[:, None], axis=2), dist)


def test_labelled_knn_stays_within_labels(rng):
    pts = rng.normal(size=(800, 3))
    labels = rng.integers(0, 4, len(pts))
    dist, idx = knn(pts, 9, labels)
    assert (labels[idx] == labels[:, None]).all()
    for lab in range(4):
        sel = np.flatnonzero(labels == lab)
        ref, _ = cKDTree(pts[sel]).query(pts[sel], k=9)
        assert np.allclose(dist[sel], ref)


def test_knn_needs_k_points():
    import pytest

    with pytest.raises(ValueError, match="at least k=9"):
        knn(np.zeros((5, 3)), 9)


def test_pca_normals_match_eigh_and_face_the_camera(rng):
    pts = rng.normal(size=(1000, 3)) * [0.3, 0.3, 0.002] + [0, 0, 1.5]
    _, idx = knn(pts, 9)
    normals, curvature = pca_normals_curvature(pts, idx)
    nbr = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", nbr, nbr))
    assert np.abs(np.abs(np.einsum("ij,ij->i", normals, vecs[:, :, 0])) - 1).max() < 1e-9
    assert (np.einsum("ij,ij->i", normals, -pts) > 0).all()
    assert np.median(curvature) < 0.01
    assert np.allclose(pca_normals(pts, idx), normals)


def test_region_growing_equals_the_loop(real_clouds):
    for pts in real_clouds.values():
        dist, idx = knn(pts, 9)
        normals, curv = pca_normals_curvature(pts, idx)
        fast = grow_regions(pts, normals, dist, idx, curvature=curv, max_curvature=0.05)
        slow = grow_regions_loop(pts, normals, dist, idx, curvature=curv, max_curvature=0.05)
        assert fast.max() == slow.max() and ((fast < 0) == (slow < 0)).all()
        for lab in range(fast.max() + 1):
            assert len(set(slow[fast == lab])) == 1


def test_two_planes_at_a_corner_are_two_regions(rng):
    g = np.arange(0.0, 0.3, 0.01)
    floor = np.array([[x, y, 0.0] for x in g for y in g])
    wall = np.array([[0.3, y, z] for y in g for z in g[1:]])
    pts = np.vstack([floor, wall]) + rng.normal(0, 0.0005, (len(floor) + len(wall), 3)) + [0, 0, 1.0]
    dist, idx = knn(pts, 9)
    normals, curv = pca_normals_curvature(pts, idx)
    labels = grow_regions(pts, normals, dist, idx, curvature=curv, max_curvature=0.05)
    assert labels.max() == 1
    assert len(set(labels[: len(floor)][labels[: len(floor)] >= 0])) == 1


def test_depth_blocks_are_medians_of_their_valid_pixels(rng):
    from exo_service.perception.depth import Intrinsics, depth_to_points

    for stride in (1, 2, 3, 4, 5, 6, 8):
        depth = rng.normal(1.5, 0.1, (8 * stride, 5 * stride))
        depth[rng.random(depth.shape) < 0.3] = 0.0
        depth[rng.random(depth.shape) < 0.05] = np.nan
        if stride % 2:
            depth = np.round(depth, 1)  # ties
        intr = Intrinsics(100.0, 100.0, 10.0, 10.0, depth.shape[1], depth.shape[0])
        blocks = depth.reshape(8, stride, 5, stride).swapaxes(1, 2).reshape(8, 5, -1)
        want = []
        for row in blocks:
            for vals in row:
                vals = vals[np.isfinite(vals) & (vals > 0)]
                if len(vals) and 2 * len(vals) >= stride * stride:
                    want.append(np.median(vals))
        got = depth_to_points(depth, intr, stride=stride)[:, 2]
        assert np.allclose(got, want, rtol=0, atol=1e-12), stride
