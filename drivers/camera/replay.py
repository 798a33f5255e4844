"""Replay: depth images or point clouds from files, in order, at a fixed rate or at their own."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from exo_service.perception.inputs import load

from ..lifecycle import Component, DriverError, State, Status
from . import DepthFrame


class ReplayCamera(Component):
    """Plays files (depth images with intrinsics beside them, or clouds in metres) as frames.

    With ``fps`` > 0 frames come at that rate; with 0, at the recording's own pace:
    the spacing of the files' modification times, as a recorder writing live leaves them.
    """

    name = "camera"

    def __init__(self, files: list[str], fps: float = 30.0, loop: bool = False, units: str = "m"):
        super().__init__()
        if not files:
            raise DriverError("camera: replay needs files (camera.files)")
        self.files, self.fps, self.loop, self.units = list(files), fps, loop, units
        self._frames: list[DepthFrame] = []
        self._offsets: list[float] = []
        self._next = 0
        self._t_start = 0.0

    def _on_configure(self) -> None:
        from exo_service.perception.inputs import InputError

        mtimes = []
        for i, path in enumerate(self.files):
            try:
                loaded = load(path, units=self.units)
            except InputError as exc:
                raise DriverError(f"camera: replay: {exc}") from None
            if loaded.kind == "depth":
                mm = np.round(loaded.depth_m * 1000.0).astype(np.uint16)
                self._frames.append(DepthFrame(mm, loaded.intrinsics, 0.0, i))
            else:
                self._frames.append(DepthFrame(None, None, 0.0, i, points_m=loaded.points))
            mtimes.append(Path(path).stat().st_mtime)
        if self.fps > 0:
            self._offsets = [i / self.fps for i in range(len(self._frames))]
        else:
            self._offsets = [m - mtimes[0] for m in mtimes]
            if any(b < a for a, b in zip(self._offsets, self._offsets[1:])):
                raise DriverError("camera: replay at the files' own pace needs them in time order")

    def _on_activate(self) -> None:
        self._t_start = time.monotonic()
        self._next = 0

    def _offset(self, k: int) -> float:
        n = len(self._frames)
        span = self._offsets[-1] + (self._offsets[-1] / max(n - 1, 1) if n > 1 else 1.0)
        return (k // n) * span + self._offsets[k % n]

    def read(self) -> tuple[Status, DepthFrame | None]:
        """The newest file whose time has come, or None; never waits.

        Frames whose time passed while the reader was busy are dropped (and counted),
        as a camera's non-blocking queue drops them: a slow reader sees fresh frames,
        not a growing backlog.
        """
        self.require(State.ACTIVE)
        if self._next >= len(self._frames) and not self.loop:
            return Status.good(), None
        now = time.monotonic() - self._t_start
        if now < self._offset(self._next):
            return Status.good(), None
        while (self.loop or self._next + 1 < len(self._frames)) and now >= self._offset(self._next + 1):
            self._next += 1
            self.health.count("dropped")
        f = self._frames[self._next % len(self._frames)]
        seq = self._next
        self._next += 1
        self.health.ok()
        # Stamped when the camera would have delivered it, not when the reader got round to it.
        return Status.good(), DepthFrame(f.depth_mm, f.intrinsics, self._t_start + self._offset(seq), seq, f.points_m)
