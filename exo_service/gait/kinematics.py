"""Planar two-link leg (thigh l1, shank l2) in the sagittal plane: x forward, z up.

Angle convention, everywhere in the project: hip angle th_h is the thigh from the
downward vertical, positive forward (flexion); knee angle th_k is the flexion
between thigh and shank, 0 straight, positive bending the shank backward:

    knee  = hip  + l1 (sin th_h, -cos th_h)
    foot  = knee + l2 (sin(th_h - th_k), -cos(th_h - th_k))

The foot point is where the leg meets the ground (no separate ankle height).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class GaitError(ValueError):
    """A stair or a motion that cannot be planned safely; the message says why."""


@dataclass(frozen=True)
class Leg:
    """Segment lengths (m); defaults are the exoskeleton's."""

    l1: float = 0.40
    l2: float = 0.56

    @property
    def length(self) -> float:
        return self.l1 + self.l2

    def fk(self, hip_rad, knee_rad):
        """Knee and foot positions relative to the hip, each (..., 2)."""
        hip_rad, knee_rad = np.asarray(hip_rad, float), np.asarray(knee_rad, float)
        knee = self.l1 * np.stack([np.sin(hip_rad), -np.cos(hip_rad)], axis=-1)
        shank = hip_rad - knee_rad
        return knee, knee + self.l2 * np.stack([np.sin(shank), -np.cos(shank)], axis=-1)

    def ik_many(self, foot_rel_hip: np.ndarray) -> np.ndarray:
        """:meth:`ik` for (M, 2) foot positions at once: (M, 2) [hip, knee] (rad).

        Raises :class:`GaitError` naming the first point out of reach.
        """
        rel = np.asarray(foot_rel_hip, float)
        dx, dz = rel[:, 0], rel[:, 1]
        r2 = dx * dx + dz * dz
        r = np.sqrt(r2)
        bad = ~np.isfinite(r) | (r > self.length + 1e-9) | (r < abs(self.l1 - self.l2) - 1e-9)
        if bad.any():
            self.ik(rel[int(np.argmax(bad))])  # raises, with the scalar version's message
        cos_k = np.clip((r2 - self.l1**2 - self.l2**2) / (2 * self.l1 * self.l2), -1.0, 1.0)
        knee = np.arccos(cos_k)
        hip = np.arctan2(dx, -dz) + np.arctan2(self.l2 * np.sin(knee), self.l1 + self.l2 * np.cos(knee))
        return np.stack([hip, knee], axis=1)

    def ik_straight(self, foot_rel_hip: np.ndarray) -> np.ndarray:
        """:meth:`ik_many` for a leg held straight, (M, 2) [hip, knee = 0]: the direction of the foot alone.

        Through :meth:`ik_many` a straight leg's knee is the square root of the rounding of
        its length (about 1e-8 rad of jitter), which a path's third differences amplify to
        hundreds of rad per u^3. Raises :class:`GaitError` where the foot is not a leg's
        length from the hip (within 1e-9 m).
        """
        rel = np.asarray(foot_rel_hip, float)
        r = np.hypot(rel[:, 0], rel[:, 1])
        bad = ~(np.abs(r - self.length) <= 1e-9)
        if bad.any():
            k = int(np.argmax(bad))
            raise GaitError(f"a straight leg's foot at {r[k]:.6f} m from the hip, not {self.length:.6f} m")
        return np.stack([np.arctan2(rel[:, 0], -rel[:, 1]), np.zeros(len(rel))], axis=1)

    def ik(self, foot_rel_hip) -> tuple[float, float]:
        """Hip and knee angles (rad) putting the foot at ``foot_rel_hip`` (x, z), knee bent backward.

        Raises :class:`GaitError` when the point is out of reach.
        """
        dx, dz = float(foot_rel_hip[0]), float(foot_rel_hip[1])
        r2 = dx * dx + dz * dz
        r = math.sqrt(r2) if math.isfinite(r2) else float("nan")
        if not math.isfinite(r):
            raise GaitError(f"foot position {foot_rel_hip} is not finite")
        if r > self.length + 1e-9 or r < abs(self.l1 - self.l2) - 1e-9:
            raise GaitError(f"foot at {r:.3f} m from the hip is out of reach "
                            f"({abs(self.l1 - self.l2):.2f}..{self.length:.2f} m)")
        cos_k = min(1.0, max(-1.0, (r2 - self.l1**2 - self.l2**2) / (2 * self.l1 * self.l2)))
        knee = math.acos(cos_k)
        # Direction of the foot from the hip, from the downward vertical, plus the thigh's lead over it.
        hip = math.atan2(dx, -dz) + math.atan2(self.l2 * math.sin(knee), self.l1 + self.l2 * math.cos(knee))
        return hip, knee
