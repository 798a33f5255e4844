"""Reading point clouds and depth images from files, with errors that name the problem.

Clouds: PLY (open3d), PCD (:mod:`.pcd`; open3d for compressed ones), ``.npy``
(N x 3), ``.mat`` (the reference implementation's files: variable ``P_present``). Depth images: 16-bit PNG or a
2-D ``.npy``, millimetres, 0 = no data, with pinhole intrinsics given or read from
a JSON file beside the image (``<name>.json`` with fx, fy, cx, cy).
"""

from __future__ import annotations

import json
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .depth import Intrinsics
from .pcd import PcdError, read_pcd

CLOUD_SUFFIXES = (".ply", ".pcd", ".npy", ".mat")
DEPTH_SUFFIXES = (".png", ".npy")
UNITS = {"m": 1.0, "mm": 1e-3}
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


class InputError(ValueError):
    """A file that cannot be measured; ``str()`` is one line naming the file and the problem."""

    def __init__(self, path: str | Path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


@dataclass
class Loaded:
    """What a file held: a cloud (N x 3, metres, its own frame) or a depth image (metres) and intrinsics."""

    path: str
    points: np.ndarray | None = None
    depth_m: np.ndarray | None = None
    intrinsics: Intrinsics | None = None

    @property
    def kind(self) -> str:
        return "cloud" if self.points is not None else "depth"


def load(path: str | Path, units: str = "m", intrinsics: Intrinsics | None = None) -> Loaded:
    """Read ``path``; raise :class:`InputError` for anything that is not a measurable cloud or image."""
    p = Path(path)
    if units not in UNITS:
        raise InputError(p, f"unknown unit {units!r} (use m or mm)")
    suffix = p.suffix.lower()
    if suffix not in CLOUD_SUFFIXES + DEPTH_SUFFIXES:
        raise InputError(p, f"unknown file type {suffix or '(none)'!r}; expected one of .ply .pcd .npy .mat .png")
    if not p.exists():
        raise InputError(p, "no such file")
    if not p.is_file():
        raise InputError(p, "not a regular file")
    if p.stat().st_size == 0:
        raise InputError(p, "empty file")
    try:
        if suffix == ".pcd":
            try:
                pts = read_pcd(p)
            except PcdError as exc:
                raise InputError(p, str(exc)) from None
            return _cloud(p, pts if pts is not None else _read_open3d(p), units)
        if suffix == ".ply":
            return _cloud(p, _read_open3d(p), units)
        if suffix == ".mat":
            return _cloud(p, _read_mat(p), units)
        if suffix == ".png":
            return _depth(p, _read_png(p), intrinsics)
        array = _read_npy(p)
        if array.ndim == 2 and array.shape[1] == 3:
            return _cloud(p, array, units)
        if array.ndim == 2:
            return _depth(p, array, intrinsics)
        raise InputError(p, f"expected an N x 3 cloud or an H x W depth image, got shape {array.shape}")
    except InputError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise InputError(p, f"corrupt or truncated file ({type(exc).__name__}: {exc})") from None


def _read_open3d(p: Path) -> np.ndarray:
    import open3d as o3d

    declared = _declared_points(p)
    # open3d reports a bad file on stdout (which carries the JSON results) and
    # returns an empty or partly garbage cloud instead of raising: capture what it
    # prints and treat a reported failure as what it is.
    with _CapturedOutput() as out:
        cloud = o3d.io.read_point_cloud(str(p), format="auto", remove_nan_points=False,
                                        remove_infinite_points=False, print_progress=False)
    report = out.text
    failure = next((line.strip() for line in report.splitlines()
                    if "failed" in line.lower() or "error" in line.lower()), None)
    if failure:
        raise InputError(p, f"corrupt or truncated file ({_ANSI.sub('', failure)})")
    pts = np.asarray(cloud.points)
    if len(pts) == 0:
        raise InputError(p, "no points could be read (empty, truncated or corrupt file)")
    if declared is not None and len(pts) < declared:
        raise InputError(p, f"truncated: the header declares {declared} points, {len(pts)} could be read")
    return pts


def _declared_points(p: Path) -> int | None:
    """Point count from a PLY ('element vertex N') or PCD ('POINTS N') header, if it has one."""
    with open(p, "rb") as f:
        head = f.read(4096)
    for raw in head.split(b"\n"):
        words = raw.strip().split()
        if len(words) == 3 and words[:2] == [b"element", b"vertex"] and words[2].isdigit():
            return int(words[2])
        if len(words) == 2 and words[0] == b"POINTS" and words[1].isdigit():
            return int(words[1])
        if raw.strip() in (b"end_header",) or raw.startswith(b"DATA"):
            break
    return None


class _CapturedOutput:
    """Collect what a C++ library writes to file descriptors 1 and 2."""

    def __enter__(self):
        import os
        import sys
        import tempfile

        sys.stdout.flush()
        sys.stderr.flush()
        self._file = tempfile.TemporaryFile()
        self._saved = (os.dup(1), os.dup(2))
        os.dup2(self._file.fileno(), 1)
        os.dup2(self._file.fileno(), 2)
        self.text = ""
        return self

    def __exit__(self, *exc):
        import os

        os.dup2(self._saved[0], 1)
        os.dup2(self._saved[1], 2)
        for fd in self._saved:
            os.close(fd)
        self._file.seek(0)
        self.text = self._file.read().decode("utf-8", "replace")
        self._file.close()
        return False


def _read_mat(p: Path) -> np.ndarray:
    from scipy.io import loadmat

    data = loadmat(str(p))
    if "P_present" in data:
        return np.asarray(data["P_present"], dtype=float)
    arrays = [k for k, v in data.items() if not k.startswith("__") and isinstance(v, np.ndarray)]
    if len(arrays) == 1:
        return np.asarray(data[arrays[0]], dtype=float)
    raise InputError(p, f"no variable P_present (found: {', '.join(arrays) or 'none'})")


def _read_npy(p: Path) -> np.ndarray:
    array = np.load(p, allow_pickle=False)
    if not np.issubdtype(array.dtype, np.number):
        raise InputError(p, f"expected numbers, got dtype {array.dtype}")
    return array


def _read_png(p: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(p) as img:
        img.load()
        if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
            raise InputError(p, f"expected a 16-bit depth PNG, got mode {img.mode}")
        return np.asarray(img, dtype=np.float64)


def _cloud(p: Path, array: np.ndarray, units: str) -> Loaded:
    array = np.asarray(array, dtype=float)
    if array.ndim != 2 or array.shape[1] != 3:
        raise InputError(p, f"expected an N x 3 array, got shape {array.shape}")
    if len(array) == 0:
        raise InputError(p, "no points")
    finite = np.isfinite(array).all(axis=1)
    if not finite.any():
        raise InputError(p, "only NaN or infinite values")
    return Loaded(str(p), points=array[finite] * UNITS[units])


def _depth(p: Path, array: np.ndarray, intrinsics: Intrinsics | None) -> Loaded:
    depth_mm = np.asarray(array, dtype=float)
    if depth_mm.size == 0:
        raise InputError(p, "empty depth image")
    valid = np.isfinite(depth_mm) & (depth_mm > 0)
    if not valid.any():
        raise InputError(p, "no valid depth (all zero, NaN or infinite)")
    intr = intrinsics or _sidecar_intrinsics(p)
    if intr is None:
        raise InputError(p, "a depth image needs intrinsics: --intrinsics FX,FY,CX,CY or a .json beside it")
    if (intr.height, intr.width) != depth_mm.shape:
        intr = Intrinsics(intr.fx, intr.fy, intr.cx, intr.cy, depth_mm.shape[1], depth_mm.shape[0])
    return Loaded(str(p), depth_m=np.where(valid, depth_mm, 0.0) * 1e-3, intrinsics=intr)


def _sidecar_intrinsics(p: Path) -> Intrinsics | None:
    side = p.with_suffix(".json")
    if not side.exists():
        return None
    try:
        data = json.loads(side.read_text())
        return Intrinsics(float(data["fx"]), float(data["fy"]), float(data["cx"]), float(data["cy"]),
                          int(data.get("width", 1)), int(data.get("height", 1)))
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(side, f"bad intrinsics file ({exc})") from None


def parse_intrinsics(text: str) -> Intrinsics:
    """``FX,FY,CX,CY`` (pixels) to intrinsics; image size is taken from the image."""
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"bad --intrinsics {text!r}: expected FX,FY,CX,CY") from None
    return Intrinsics(fx, fy, cx, cy, 1, 1)


def save_depth_png(path: str | Path, depth_m: np.ndarray, intrinsics: Intrinsics) -> None:
    """Write a 16-bit PNG in millimetres and its intrinsics JSON beside it."""
    from PIL import Image

    p = Path(path)
    mm = np.clip(np.round(np.nan_to_num(depth_m) * 1000.0), 0, 65535).astype(np.uint16)
    Image.fromarray(mm).save(p)
    p.with_suffix(".json").write_text(json.dumps({"fx": intrinsics.fx, "fy": intrinsics.fy, "cx": intrinsics.cx,
                                                  "cy": intrinsics.cy, "width": intrinsics.width,
                                                  "height": intrinsics.height}, indent=1))
