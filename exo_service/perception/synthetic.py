"""Synthetic depth frames of stairs seen by an OAK-D-like stereo camera, with ground truth.

World frame: the stair frame, x up/down the stairs (horizontal), y left, z up;
the floor the wearer stands on is z = 0 and the camera is at (0, 0, height),
turned by ``yaw`` from the stair axis, pitched down by ``pitch`` and rolled by
``roll``. Depth is along the optical axis (the z of the optical frame), as a
stereo camera reports it, in metres; 0 marks pixels without a measurement.

Noise model of a stereo pair: disparity noise sigma_d (px) becomes depth noise
sigma_z = z^2 sigma_d / (f B); pixels drop out at random; at depth edges some
pixels mix the near and far surfaces (the matching window straddles the edge).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .depth import Intrinsics


@dataclass(frozen=True)
class StereoCamera:
    """Geometry and noise of the simulated camera (OAK-D-like defaults)."""

    width: int = 640
    height: int = 400
    hfov_deg: float = 72.0
    baseline_m: float = 0.075
    sigma_d_px: float = 0.1
    dropout: float = 0.01
    mixed_fraction: float = 0.3
    min_range_m: float = 0.2
    max_range_m: float = 6.0

    def intrinsics(self) -> Intrinsics:
        f = (self.width / 2.0) / np.tan(np.deg2rad(self.hfov_deg) / 2.0)
        return Intrinsics(fx=f, fy=f, cx=(self.width - 1) / 2.0, cy=(self.height - 1) / 2.0,
                          width=self.width, height=self.height)


@dataclass(frozen=True)
class Pose:
    """Camera pose over the stair frame (m, degrees)."""

    height_m: float = 1.1
    pitch_deg: float = 40.0
    roll_deg: float = 0.0
    yaw_deg: float = 0.0
    x_m: float = 0.0

    def world_from_optical(self) -> np.ndarray:
        """Rotation from the optical frame (x right, y down, z forward) to the stair frame."""
        p, r, y = np.deg2rad([self.pitch_deg, self.roll_deg, self.yaw_deg])
        optical_to_body = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
        ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
        rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
        return rz @ ry @ rx @ optical_to_body


@dataclass(frozen=True)
class Scene:
    """A scene in the stair frame.

    ``kind``: "stairs" (``direction`` ascending or descending), "flat", "ramp"
    (``ramp_deg`` up from ``first_step_m``), "curb" (one step up, a deep platform
    behind) or "clutter" (boxes and poles on a floor, seeded by ``seed``).
    ``rises_m``, when given, is each step's own rise, nearest first (``steps`` of
    them); ``rise_m`` is then unused by the geometry.
    """

    kind: str = "stairs"
    direction: str = "ascending"
    rise_m: float = 0.15
    run_m: float = 0.28
    steps: int = 4
    width_m: float = 1.2
    first_step_m: float = 0.6
    walls: bool = True
    legs: bool = False
    ramp_deg: float = 6.0
    seed: int = 0
    rises_m: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in ("stairs", "flat", "ramp", "curb", "clutter"):
            raise ValueError(f"unknown scene kind {self.kind!r}")
        if self.direction not in ("ascending", "descending"):
            raise ValueError(f"unknown direction {self.direction!r}")
        if self.rises_m and (len(self.rises_m) != self.steps or min(self.rises_m) <= 0):
            raise ValueError(f"rises_m needs {self.steps} positive rises (one per step), got {self.rises_m}")

    def step_rises_m(self) -> list[float]:
        """Each step's rise (m), nearest first."""
        return list(self.rises_m) if self.rises_m else [self.rise_m] * self.steps

    @property
    def has_stairs(self) -> bool:
        return self.kind in ("stairs", "curb")

    def boxes(self) -> np.ndarray:
        """(M, 7) boxes: x0, x1, y0, y1, z0, z1, yaw (rad, about the box centre)."""
        big, w = 50.0, self.width_m / 2.0
        d, h, r = self.first_step_m, self.rise_m, self.run_m
        tops = np.cumsum(self.step_rises_m())  # tread i's height above (or depth below) the floor
        out: list[list[float]] = []
        if self.kind == "stairs" and self.direction == "descending":
            out.append([-big, d, -big, big, -big, 0.0, 0.0])
            for i in range(1, self.steps + 1):
                x1 = d + i * r if i < self.steps else big
                out.append([d + (i - 1) * r, x1, -w, w, -big, -tops[i - 1], 0.0])
            out.append([d, big, -big, big, -big, -tops[-1] - 1.0, 0.0])
        else:
            out.append([-big, big, -big, big, -big, 0.0, 0.0])
        if self.kind == "stairs" and self.direction == "ascending":
            for i in range(1, self.steps + 1):
                out.append([d + (i - 1) * r, d + i * r if i < self.steps else big, -w, w, 0.0, tops[i - 1], 0.0])
        elif self.kind == "curb":
            out.append([d, big, -w, w, 0.0, h, 0.0])
        elif self.kind == "clutter":
            rng = np.random.default_rng(self.seed)
            for _ in range(rng.integers(3, 7)):
                cx, cy = rng.uniform(0.5, 2.2), rng.uniform(-0.6, 0.6)
                sx, sy, sz = rng.uniform(0.06, 0.3), rng.uniform(0.06, 0.3), rng.uniform(0.05, 0.35)
                out.append([cx - sx, cx + sx, cy - sy, cy + sy, 0.0, sz, rng.uniform(-0.8, 0.8)])
        if self.walls and self.kind != "flat":
            bottom = -big if self.direction == "descending" and self.kind == "stairs" else 0.0
            out.append([-0.5, big, w, w + 0.1, bottom, 2.5, 0.0])
            out.append([-0.5, big, -w - 0.1, -w, bottom, 2.5, 0.0])
        return np.array(out)

    def cylinders(self) -> np.ndarray:
        """(M, 5) vertical cylinders: x, y, radius, z0, z1 (the wearer's legs, clutter poles)."""
        out: list[list[float]] = []
        if self.legs:
            out += [[0.18, 0.11, 0.065, 0.0, 0.9], [0.05, -0.11, 0.065, 0.0, 0.9]]
        if self.kind == "clutter":
            rng = np.random.default_rng(self.seed + 1)
            for _ in range(rng.integers(1, 4)):
                out.append([rng.uniform(0.6, 2.0), rng.uniform(-0.5, 0.5), rng.uniform(0.03, 0.12), 0.0,
                            rng.uniform(0.3, 1.0)])
        return np.zeros((0, 5)) if not out else np.array(out)

    def ramp(self) -> np.ndarray:
        """(4,) ramp x0, x1, half width, slope (rad); zeros when none."""
        if self.kind != "ramp":
            return np.zeros(4)
        return np.array([self.first_step_m, self.first_step_m + 3.0, self.width_m / 2.0, np.deg2rad(self.ramp_deg)])


@dataclass
class Frame:
    """A rendered frame and its ground truth (stair figures in metres)."""

    depth_m: np.ndarray
    intrinsics: Intrinsics
    pose: Pose
    scene: Scene
    truth: dict = field(default_factory=dict)


@njit(cache=True, nogil=True)
def _raycast(dirs, origin, boxes, cylinders, ramp):
    """Nearest hit distance along each ray (t such that hit = origin + t * dir), inf if none."""
    n = dirs.shape[0]
    out = np.full(n, np.inf)
    for q in range(n):
        dx, dy, dz = dirs[q, 0], dirs[q, 1], dirs[q, 2]
        best = np.inf
        for b in range(boxes.shape[0]):
            x0, x1, y0, y1, z0, z1, yaw = boxes[b]
            ox, oy, oz = origin[0], origin[1], origin[2]
            rx, ry = dx, dy
            if yaw != 0.0:
                cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
                c, s = np.cos(-yaw), np.sin(-yaw)
                px, py = ox - cx, oy - cy
                ox, oy = c * px - s * py + cx, s * px + c * py + cy
                rx, ry = c * dx - s * dy, s * dx + c * dy
            tmin, tmax = 0.0, best
            ok = True
            for lo, hi, o, d in ((x0, x1, ox, rx), (y0, y1, oy, ry), (z0, z1, oz, dz)):
                if abs(d) < 1e-15:
                    if o < lo or o > hi:
                        ok = False
                        break
                else:
                    t1, t2 = (lo - o) / d, (hi - o) / d
                    if t1 > t2:
                        t1, t2 = t2, t1
                    tmin = max(tmin, t1)
                    tmax = min(tmax, t2)
                    if tmin > tmax:
                        ok = False
                        break
            if ok and tmin > 1e-9 and tmin < best:
                best = tmin
        for c in range(cylinders.shape[0]):
            cx, cy, rad, z0, z1 = cylinders[c]
            px, py = origin[0] - cx, origin[1] - cy
            a = dx * dx + dy * dy
            if a < 1e-15:
                continue
            bq = px * dx + py * dy
            cq = px * px + py * py - rad * rad
            disc = bq * bq - a * cq
            if disc < 0:
                continue
            t = (-bq - np.sqrt(disc)) / a
            if t > 1e-9 and t < best:
                z = origin[2] + t * dz
                if z0 <= z <= z1:
                    best = t
        if ramp[3] != 0.0:
            x0, x1, hw, slope = ramp[0], ramp[1], ramp[2], ramp[3]
            k = np.tan(slope)
            den = dz - k * dx
            if abs(den) > 1e-15:
                t = (k * (origin[0] - x0) - origin[2]) / den
                if t > 1e-9 and t < best:
                    x = origin[0] + t * dx
                    y = origin[1] + t * dy
                    if x0 <= x <= x1 and abs(y) <= hw:
                        best = t
        out[q] = best
    return out


def view_bottom_m(pose: Pose, camera: StereoCamera = StereoCamera()) -> float:
    """How far ahead the bottom row of the image meets the floor (m), the camera ``pose.height_m`` above it."""
    half = np.arctan((camera.height / 2) / camera.intrinsics().fy)
    return pose.height_m / np.tan(np.deg2rad(pose.pitch_deg) + half)


def near_edge_scenes(count: int, seed: int = 7) -> list[tuple[Scene, Pose]]:
    """Seeded staircases, up and down alternately, whose first edge is near the bottom of the image (2 cm
    short of it to 12 cm beyond): as a wearer standing close to the stairs sees them."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        pose = Pose(height_m=rng.uniform(0.95, 1.3), pitch_deg=rng.uniform(35, 55), roll_deg=rng.uniform(-3, 3),
                    yaw_deg=rng.uniform(-8, 8))
        out.append((Scene(direction="ascending" if i % 2 == 0 else "descending", rise_m=rng.uniform(0.12, 0.18),
                          run_m=rng.uniform(0.25, 0.32), steps=int(rng.integers(3, 6)),
                          first_step_m=view_bottom_m(pose) + rng.uniform(-0.02, 0.12), seed=i), pose))
    return out


def render(scene: Scene, pose: Pose, camera: StereoCamera = StereoCamera(), seed: int = 0) -> Frame:
    """Render one noisy depth frame (metres, optical z; 0 = no measurement)."""
    intr = camera.intrinsics()
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, dtype=float)], axis=-1)
    rot = pose.world_from_optical()
    dirs = rays.reshape(-1, 3) @ rot.T
    origin = np.array([pose.x_m, 0.0, pose.height_m])
    # With unnormalised rays (optical z = 1) the ray parameter is the depth itself.
    depth = _raycast(np.ascontiguousarray(dirs), origin, scene.boxes(), scene.cylinders(), scene.ramp())
    depth = depth.reshape(camera.height, camera.width)
    depth[~np.isfinite(depth) | (depth > camera.max_range_m) | (depth < camera.min_range_m)] = 0.0
    depth = _stereo_noise(depth, camera, intr.fx, np.random.default_rng(seed))
    truth = {"has_stairs": scene.has_stairs,
             "direction": scene.direction if scene.has_stairs else None,
             "rise_m": scene.rise_m if scene.has_stairs else None,
             "run_m": scene.run_m if scene.kind == "stairs" else None,
             "first_step_m": (scene.first_step_m - pose.x_m) if scene.has_stairs else None}
    return Frame(depth, intr, pose, scene, truth)


def _stereo_noise(depth: np.ndarray, cam: StereoCamera, f: float, rng: np.random.Generator) -> np.ndarray:
    valid = depth > 0
    out = depth.copy()
    # Mixed pixels where the depth jumps: the window straddles both surfaces.
    near = np.minimum.reduce([np.roll(depth, s, axis=a) for a in (0, 1) for s in (-1, 1)])
    far = np.maximum.reduce([np.roll(depth, s, axis=a) for a in (0, 1) for s in (-1, 1)])
    edge = valid & (near > 0) & ((far - near) > 0.03 * depth)
    mix = edge & (rng.random(depth.shape) < cam.mixed_fraction)
    alpha = rng.random(depth.shape)
    out[mix] = (alpha * near + (1 - alpha) * far)[mix]
    sigma = out**2 * cam.sigma_d_px / (f * cam.baseline_m)
    out = out + rng.normal(size=depth.shape) * sigma
    out[~valid | (rng.random(depth.shape) < cam.dropout)] = 0.0
    # The camera reports whole millimetres.
    return np.round(out * 1000.0) / 1000.0
