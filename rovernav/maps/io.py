"""Map loaders: ROS map_server YAML + PGM/PNG, ``.npy`` arrays and plain text grids.

All file formats are stored the way they are viewed: the first row is the top of the map
(largest y). The loaders flip them into :class:`OccupancyGrid`'s bottom-up storage.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import yaml
from PIL import Image

from rovernav.errors import MapFileNotFound, MapFormatError
from rovernav.maps.grid import OccupancyGrid

_MODES = ("trinary", "scale", "raw")


def load_map(path: str | os.PathLike, *, unknown_as_occupied: bool = True,
             resolution: float = 1.0, origin: tuple[float, float] = (0.0, 0.0)) -> OccupancyGrid:
    """Load a map by its file name's ending.

    ``.yaml``/``.yml``: map_server description; ``.npy``: array (non-zero = occupied);
    ``.txt``/``.map``: text grid. ``resolution`` and ``origin`` apply to ``.npy`` (text grids may
    carry their own in a header). Raises :class:`MapError` subclasses naming the file and problem.
    """
    p = Path(path)
    if not p.is_file():
        raise MapFileNotFound(p, "no such map file")
    suffix = p.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return load_map_server(p, unknown_as_occupied=unknown_as_occupied)
    if suffix == ".npy":
        return load_npy(p, resolution=resolution, origin=origin)
    if suffix in (".txt", ".map"):
        return load_text(p, resolution=resolution, origin=origin,
                         unknown_as_occupied=unknown_as_occupied)
    raise MapFormatError(p, f"unsupported map file type {suffix!r} (use .yaml, .npy or .txt)")


# --- map_server ----------------------------------------------------------------------------------
def _number(p: Path, key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MapFormatError(p, f"'{key}' must be a finite number, got {value!r}")
    return float(value)


def load_map_server(path: str | os.PathLike, *, unknown_as_occupied: bool = True) -> OccupancyGrid:
    """Load a ROS map_server map (YAML + PGM/PNG), with map_server's pixel semantics.

    Keys: ``image``, ``resolution``, ``origin`` [x, y, yaw], ``negate``, ``occupied_thresh``,
    ``free_thresh``, ``mode`` (trinary (default), scale, raw). A pixel's occupancy probability is
    ``(255 - v) / 255`` (``v / 255`` with ``negate: 1``); above ``occupied_thresh`` it is occupied,
    below ``free_thresh`` free, otherwise unknown (trinary) or a cost (scale, 1..99). Unknown cells
    are occupied unless ``unknown_as_occupied=False``. A non-zero origin yaw is refused.
    """
    p = Path(path)
    if not p.is_file():
        raise MapFileNotFound(p, "no such map file")
    try:
        doc = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        where = getattr(e, "problem_mark", None)
        at = f" at line {where.line + 1}" if where is not None else ""
        raise MapFormatError(p, f"malformed YAML{at}: {getattr(e, 'problem', e)}") from None
    except UnicodeDecodeError:
        raise MapFormatError(p, "not a text (YAML) file") from None
    if not isinstance(doc, dict):
        raise MapFormatError(p, "expected a YAML mapping with keys image, resolution, origin, ...")
    for key in ("image", "resolution", "origin"):
        if key not in doc:
            raise MapFormatError(p, f"missing required key '{key}'")
    known = {"image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"}
    unknown_keys = sorted(set(doc) - known)
    if unknown_keys:
        raise MapFormatError(p, f"unknown key(s) {unknown_keys}; known: {sorted(known)}")

    res = _number(p, "resolution", doc["resolution"])
    if res <= 0:
        raise MapFormatError(p, f"'resolution' must be > 0 m/cell, got {res:g}")
    origin = doc["origin"]
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise MapFormatError(p, f"'origin' must be [x, y, yaw], got {origin!r}")
    ox, oy, oyaw = (_number(p, f"origin[{i}]", v) for i, v in enumerate(origin))
    if oyaw != 0.0:
        raise MapFormatError(p, f"origin yaw {oyaw:g} rad is not supported: rotated maps are not "
                                "handled; re-export the map with yaw 0")
    negate = doc.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise MapFormatError(p, f"'negate' must be 0 or 1, got {negate!r}")
    occ_t = _number(p, "occupied_thresh", doc.get("occupied_thresh", 0.65))
    free_t = _number(p, "free_thresh", doc.get("free_thresh", 0.196))
    if not (0.0 <= free_t < occ_t <= 1.0):
        raise MapFormatError(p, f"thresholds must satisfy 0 <= free_thresh < occupied_thresh <= 1, "
                                f"got free_thresh={free_t:g}, occupied_thresh={occ_t:g}")
    mode = doc.get("mode", "trinary")
    if mode not in _MODES:
        raise MapFormatError(p, f"'mode' must be one of {list(_MODES)}, got {mode!r}")
    if not isinstance(doc["image"], str) or not doc["image"]:
        raise MapFormatError(p, f"'image' must be a file name, got {doc['image']!r}")

    img_path = Path(doc["image"])
    if not img_path.is_absolute():
        img_path = p.parent / img_path
    value, alpha = _read_image(img_path)

    value = value.astype(np.float64)
    prob = value / 255.0 if negate else (255.0 - value) / 255.0
    occupied = prob > occ_t
    free = prob < free_t
    if alpha is not None:
        transparent = alpha < 255
        occupied &= ~transparent
        free &= ~transparent
    cost = None
    if mode == "raw":
        occupied = value >= 100          # raw: the pixel value is the occupancy (0..100)
        free = value <= 0
        cost = np.clip(value, 0, 255).astype(np.uint8)
    elif mode == "scale":
        cost = np.zeros(value.shape, np.uint8)
        cost[occupied] = 100
        mid = ~occupied & ~free
        if alpha is not None:
            mid &= alpha == 255
        cost[mid] = np.clip(99.0 * (prob[mid] - free_t) / (occ_t - free_t), 1, 99).astype(np.uint8)
    unknown = ~occupied & ~free
    if mode == "scale":
        unknown = alpha < 255 if alpha is not None else np.zeros_like(occupied)
    grid_occ = occupied | unknown if unknown_as_occupied else occupied
    flip = np.flipud
    return OccupancyGrid(
        flip(grid_occ).copy(), res, (ox, oy), flip(unknown).copy(),
        None if cost is None else flip(cost).copy(), str(p),
        {"mode": mode, "image": str(img_path), "unknown_as_occupied": unknown_as_occupied})


def _read_image(img_path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Grey value (H, W) in 0..255 (channels averaged, as map_server does) and optional alpha."""
    if not img_path.is_file():
        raise MapFileNotFound(img_path, "map image named by the YAML does not exist")
    if img_path.suffix.lower() in (".pgm", ".pnm"):
        _check_pgm_size(img_path)
    try:
        with Image.open(img_path) as im:
            im.load()
            mode = im.mode
            arr = np.asarray(im)
    except OSError as e:
        raise MapFormatError(img_path, f"cannot read image: {e}") from None
    except Image.DecompressionBombError as e:
        raise MapFormatError(img_path, f"image too large: {e}") from None
    alpha = None
    if arr.dtype != np.uint8:
        if mode.startswith("I;16") or arr.dtype == np.uint16:   # 16-bit PGM: scale to 0..255
            arr = (arr.astype(np.float64) / 257.0)
        else:
            raise MapFormatError(img_path, f"unsupported image mode {mode}")
    if arr.ndim == 3:
        if arr.shape[2] in (2, 4):
            alpha = arr[:, :, -1]
            arr = arr[:, :, :-1]
        arr = arr.mean(axis=2)
    return arr, alpha


def _check_pgm_size(img_path: Path) -> None:
    """Refuse a binary PGM whose pixel data does not match the size its header declares."""
    data = img_path.read_bytes()
    if data[:2] not in (b"P5", b"P2"):
        raise MapFormatError(img_path, "not a PGM file (no P5/P2 magic number)")
    if data[:2] == b"P2":
        return  # ASCII PGM: Pillow does not read it; the open below reports that clearly
    fields: list[bytes] = []
    i = 2
    while len(fields) < 3:
        while i < len(data) and data[i:i + 1].isspace():
            i += 1
        if data[i:i + 1] == b"#":
            while i < len(data) and data[i:i + 1] not in (b"\n", b"\r"):
                i += 1
            continue
        j = i
        while j < len(data) and not data[j:j + 1].isspace():
            j += 1
        if j == i:
            raise MapFormatError(img_path, "truncated PGM header")
        fields.append(data[i:j])
        i = j
    try:
        w, h, maxval = (int(f) for f in fields)
    except ValueError:
        raise MapFormatError(img_path, f"malformed PGM header {fields!r}") from None
    if w <= 0 or h <= 0 or not 0 < maxval < 65536:
        raise MapFormatError(img_path, f"PGM header declares an invalid size {w}x{h}, maxval {maxval}")
    payload = len(data) - (i + 1)
    expected = w * h * (1 if maxval < 256 else 2)
    if payload != expected:
        raise MapFormatError(img_path, f"image size does not match its header: {w}x{h} needs "
                                       f"{expected} bytes of pixels, file has {payload}")


# --- npy and text --------------------------------------------------------------------------------
def load_npy(path: str | os.PathLike, *, resolution: float = 1.0,
             origin: tuple[float, float] = (0.0, 0.0)) -> OccupancyGrid:
    """2-D ``.npy`` array in image orientation (row 0 = top); non-zero cells are occupied."""
    p = Path(path)
    if not p.is_file():
        raise MapFileNotFound(p, "no such map file")
    try:
        arr = np.load(p, allow_pickle=False)
    except (ValueError, OSError) as e:
        raise MapFormatError(p, f"not a readable .npy array: {e}") from None
    if arr.ndim != 2 or arr.size == 0:
        raise MapFormatError(p, f"expected a non-empty 2-D array, got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise MapFormatError(p, f"expected a numeric or boolean array, got dtype {arr.dtype}")
    if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
        raise MapFormatError(p, "array contains NaN or inf")
    if not (math.isfinite(resolution) and resolution > 0):
        raise MapFormatError(p, f"resolution must be > 0 m/cell, got {resolution}")
    return OccupancyGrid(np.flipud(arr != 0).copy(), resolution, origin, source=str(p))


_TEXT_CELLS = {"#": 1, "x": 1, "X": 1, "@": 1, ".": 0, " ": 0, "?": -1}


def parse_text_grid(text: str, *, name: str = "<text>", resolution: float = 1.0,
                    origin: tuple[float, float] = (0.0, 0.0),
                    unknown_as_occupied: bool = True) -> OccupancyGrid:
    """Plain text grid: ``#`` occupied, ``.`` free, ``?`` unknown; first line is the top row.

    Lines starting with ``;`` are comments; ``; key = value`` header lines set ``resolution`` (m), ``origin`` (x, y), and any
    other metadata such as ``start``/``goal`` (x, y in metres), kept in ``grid.meta``.
    """
    rows: list[list[int]] = []
    meta: dict[str, object] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.rstrip("\n\r")
        if line.startswith(";"):
            body = line[1:].strip()
            if not body:
                continue
            if "=" not in body:
                continue  # a comment
            key, value = (s.strip() for s in body.split("=", 1))
            try:
                nums = tuple(float(v) for v in value.split(","))
            except ValueError:
                meta[key] = value
                continue
            meta[key] = nums[0] if len(nums) == 1 else nums
            continue
        if not line.strip():
            continue
        try:
            rows.append([_TEXT_CELLS[c] for c in line.rstrip()])
        except KeyError as e:
            raise MapFormatError(name, f"line {lineno}: unexpected character {e.args[0]!r} "
                                       "(use '#' occupied, '.' free, '?' unknown)") from None
    if not rows:
        raise MapFormatError(name, "no grid rows")
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        raise MapFormatError(name, f"rows have different lengths {sorted(widths)}")
    if "resolution" in meta:
        resolution = meta.pop("resolution")  # type: ignore[assignment]
    if "origin" in meta:
        origin = meta.pop("origin")  # type: ignore[assignment]
    if not isinstance(resolution, float) or not (math.isfinite(resolution) and resolution > 0):
        raise MapFormatError(name, f"resolution must be > 0 m/cell, got {resolution!r}")
    if not (isinstance(origin, tuple) and len(origin) == 2):
        raise MapFormatError(name, f"origin must be 'x, y', got {origin!r}")
    arr = np.flipud(np.array(rows, dtype=np.int8))
    unknown = arr < 0
    occ = (arr > 0) | (unknown if unknown_as_occupied else False)
    return OccupancyGrid(occ.copy(), resolution, origin, unknown.copy(), source=name, meta=meta)


def load_text(path: str | os.PathLike, **kw) -> OccupancyGrid:
    p = Path(path)
    if not p.is_file():
        raise MapFileNotFound(p, "no such map file")
    try:
        text = p.read_text()
    except UnicodeDecodeError:
        raise MapFormatError(p, "not a text file") from None
    return parse_text_grid(text, name=str(p), **kw)

