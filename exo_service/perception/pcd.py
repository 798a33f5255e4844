"""PCD files (the Point Cloud Library's format, v0.7), ``DATA ascii`` and ``DATA binary``, read with numpy.

Only x, y, z are kept; other fields (rgb, intensity, normals) are read past. A
``binary_compressed`` file is left to open3d (its LZF blocks); see
:func:`read_pcd`. Layout as in PCL's documentation: a text header of ``KEY
values`` lines ending with ``DATA``, then WIDTH x HEIGHT points.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_KINDS = {"F": "f", "I": "i", "U": "u"}
_SIZES = {"F": ("4", "8"), "I": ("1", "2", "4", "8"), "U": ("1", "2", "4", "8")}  # as PCL writes them
XYZ = ("x", "y", "z")
HEADER_MAX = 65536  # bytes; a header longer than this is not a PCD header


class PcdError(ValueError):
    """A PCD file this reader cannot take; the message names what is wrong."""


def read_pcd(path: str | Path) -> np.ndarray | None:
    """The points (N x 3, float64, the file's frame and units), NaN rows kept; None for
    ``DATA binary_compressed`` (for another reader). :class:`PcdError` on a bad file."""
    with open(path, "rb") as f:
        blob = f.read()
    header, offset = _header(blob)
    data = header["DATA"][0].lower()
    if data == "binary_compressed":
        return None
    fields = header["FIELDS"]
    sizes, types = header.get("SIZE"), header.get("TYPE")
    counts = header.get("COUNT", ["1"] * len(fields))
    if sizes is None or types is None:
        raise PcdError("header has no SIZE or TYPE line")
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise PcdError(f"header gives {len(fields)} FIELDS, {len(sizes)} SIZE, {len(types)} TYPE, "
                       f"{len(counts)} COUNT: they must match")
    missing = [c for c in XYZ if c not in fields]
    if missing:
        raise PcdError(f"no {', '.join(missing)} field (FIELDS {' '.join(fields)})")
    width, height = _int(header, "WIDTH"), _int(header, "HEIGHT", 1)
    points = _int(header, "POINTS", width * height)
    if points != width * height:
        raise PcdError(f"POINTS {points} is not WIDTH x HEIGHT = {width} x {height}")
    dtype = _dtype(fields, sizes, types, counts)
    if data == "binary":
        body = blob[offset:]
        have = len(body) // dtype.itemsize
        if have < points:
            raise PcdError(f"truncated: the header declares {points} points, {have} could be read")
        rec = np.frombuffer(body, dtype=dtype, count=points)
    elif data == "ascii":
        rec = _ascii(blob[offset:], dtype, points)
    else:
        raise PcdError(f"unknown DATA {data!r} (ascii, binary or binary_compressed)")
    out = np.empty((points, 3))
    for k, c in enumerate(XYZ):
        col = rec[c]
        out[:, k] = col if col.ndim == 1 else col[:, 0]
    return out


def _header(blob: bytes) -> tuple[dict[str, list[str]], int]:
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = blob.find(b"\n", pos, HEADER_MAX)
        if end < 0:
            raise PcdError("no DATA line in the header (not a PCD file, or truncated)")
        line = blob[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        if key not in _KEYS:
            if not header:
                raise PcdError(f"not a PCD file (it begins {line[:40]!r})")
            raise PcdError(f"unknown header line {line[:40]!r}")
        if not values:
            raise PcdError(f"header line {key} has no value")
        header[key] = values
        if key == "DATA":
            if "FIELDS" not in header:
                raise PcdError("header has no FIELDS line")
            return header, pos


def _int(header: dict, key: str, default: int | None = None) -> int:
    if key not in header:
        if default is None:
            raise PcdError(f"header has no {key} line")
        return default
    text = header[key][0]
    if not text.isdigit():
        raise PcdError(f"{key} {text!r} is not a count")
    return int(text)


def _dtype(fields, sizes, types, counts) -> np.dtype:
    parts = []
    for name, size, kind, count in zip(fields, sizes, types, counts):
        if size not in _SIZES.get(kind, ()) or not count.isdigit() or int(count) < 1:
            raise PcdError(f"field {name}: SIZE {size} TYPE {kind} COUNT {count} is not a PCD field type "
                           f"(F 4 or 8, I and U 1, 2, 4 or 8 bytes, COUNT >= 1)")
        if name in XYZ and kind != "F":
            raise PcdError(f"field {name} is TYPE {kind}; coordinates must be floating point (F)")
        base = np.dtype(f"<{_KINDS[kind]}{size}")
        # Several fields may share a name ("_" for padding): numpy needs them distinct.
        parts.append((f"{name}#{len(parts)}" if name not in XYZ else name, base, (int(count),)
                      if int(count) > 1 else ()))
    try:
        return np.dtype([(n, b, s) if s else (n, b) for n, b, s in parts])
    except (TypeError, ValueError) as exc:
        raise PcdError(f"fields {' '.join(fields)}: {exc}") from None


def _ascii(body: bytes, dtype: np.dtype, points: int) -> np.ndarray:
    values_per_point = sum(int(np.prod(dtype[n].shape or (1,))) for n in dtype.names)
    # One point a line, as PCL writes and reads them: a short or long line is an error, not a shift.
    lines = [ln for ln in body.splitlines() if ln.strip()]
    if len(lines) < points:
        raise PcdError(f"truncated: the header declares {points} points, the data has {len(lines)} lines")
    flat = np.empty((points, values_per_point))
    for i, line in enumerate(lines[:points]):
        words = line.split()
        if len(words) != values_per_point:
            raise PcdError(f"ascii data: point {i} has {len(words)} values, the fields make {values_per_point}")
        try:
            flat[i] = [float(w) for w in words]
        except ValueError:
            raise PcdError(f"ascii data: point {i} has a value that is not a number: {line[:60]!r}") from None
    rec = np.empty(points, dtype=[(n, "<f8", dtype[n].shape) if dtype[n].shape else (n, "<f8")
                                  for n in dtype.names])
    col = 0
    for n in dtype.names:
        width = int(np.prod(dtype[n].shape or (1,)))
        rec[n] = flat[:, col] if width == 1 else flat[:, col:col + width]
        col += width
    return rec
