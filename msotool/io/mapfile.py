"""nav2 map_server maps: PGM image + YAML, by the rules of navigation2's ``nav2_map_server/src/map_io.cpp``.

Saving is trinary: unknown (-1) → 205, occupancy ≤ 25 → 254, ≥ 65 → 0, anything between → 205. The YAML
says ``free_thresh: 0.196`` (not map_saver's 0.25): 205 is ``occ = 1 - 205/255 = 0.196``, which 0.25 would
reload as free. Loading follows map_io for all three modes (trinary, scale, raw), including ``negate``.
Image row 0 is the top of the map, i.e. the grid's last row.
"""

from __future__ import annotations

import math
import os
import stat
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .. import yamlsafe
from ..errors import InputError
from ..model import FREE_MAX_PCT, OCCUPIED_MIN_PCT, Grid
from .atomic import write_bytes, write_text

SAVE_FREE_MAX = FREE_MAX_PCT  # occupancy ≤ this is saved as free (254)
SAVE_OCCUPIED_MIN = OCCUPIED_MIN_PCT  # occupancy ≥ this is saved as occupied (0)
YAML_FREE_THRESH = 0.196
YAML_OCCUPIED_THRESH = 0.65
MAX_CELLS = 25_000_000  # limits.max_cells' default: the cells of one map image


def grid_to_pgm_pixels(cells: np.ndarray) -> np.ndarray:
    """Trinary pixels (uint8, image orientation: row 0 = top) of int8 grid cells."""
    c = cells.astype(np.int16)
    px = np.full(c.shape, 205, dtype=np.uint8)
    known = (c >= 0) & (c <= 100)
    px[known & (c <= SAVE_FREE_MAX)] = 254
    px[known & (c >= SAVE_OCCUPIED_MIN)] = 0
    return np.ascontiguousarray(px[::-1])


def encode_pgm(pixels: np.ndarray) -> bytes:
    """Binary PGM (P5, maxval 255) of a uint8 image."""
    h, w = pixels.shape
    return f"P5\n{w} {h}\n255\n".encode("ascii") + np.ascontiguousarray(pixels, dtype=np.uint8).tobytes()


def save_map(grid: Grid, yaml_path: str | Path, image_name: str | None = None) -> None:
    """Write ``grid`` as ``<stem>.pgm`` + ``yaml_path`` in nav2 trinary format, each file atomically."""
    yaml_path = Path(yaml_path)
    image_name = image_name or yaml_path.with_suffix(".pgm").name
    write_bytes(yaml_path.parent / image_name, encode_pgm(grid_to_pgm_pixels(grid.cells)))
    write_text(yaml_path, map_yaml_text(grid, image_name))


def _num(v: float) -> str:
    return repr(round(float(v), 9) + 0.0)


def _check_cells(w: int, h: int, max_cells: int, path: Path) -> None:
    if w * h > max_cells:
        raise InputError(
            f"map image of {w} x {h} pixels is over limits.max_cells ({max_cells}); "
            f"--set limits.max_cells={w * h} reads it",
            str(path),
        )


def _header_size(data: bytes, path: Path) -> tuple[int, int] | None:
    """(width, height) from an image's header, without decoding it; None where Pillow cannot tell."""
    from io import BytesIO

    from PIL import Image

    Image.MAX_IMAGE_PIXELS = None  # the cell budget is ours (limits.max_cells), not Pillow's warning
    try:
        with Image.open(BytesIO(data)) as img:
            return int(img.size[0]), int(img.size[1])
    except Exception:
        return None


def _pnm_header(data: bytes, path: Path) -> tuple[list[bytes], int]:
    """A PGM header's four tokens (magic, width, height, maxval) and the position just after them."""
    tokens: list[bytes] = []
    pos = 0
    # header: magic, width, height, maxval, with '#' comments, then one whitespace byte
    while len(tokens) < 4:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if pos < len(data) and data[pos : pos + 1] == b"#":
            while pos < len(data) and data[pos : pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        start = pos
        while pos < len(data) and not data[pos : pos + 1].isspace() and data[pos : pos + 1] != b"#":
            pos += 1
        if start == pos:
            raise InputError("truncated PGM header", str(path))
        tokens.append(data[start:pos])
    return tokens, pos


def _read_pnm(data: bytes, path: Path, max_cells: int = MAX_CELLS) -> np.ndarray:
    """Grey levels in [0, 1] of a P5/P2 PGM, image orientation."""
    tokens, pos = _pnm_header(data, path)
    magic = tokens[0]
    try:
        w, h, maxval = int(tokens[1]), int(tokens[2]), int(tokens[3])
    except ValueError:
        raise InputError("bad PGM header", str(path)) from None
    if w <= 0 or h <= 0 or not 0 < maxval < 65536:
        raise InputError(f"bad PGM size {w}x{h} maxval {maxval}", str(path))
    _check_cells(w, h, max_cells, path)
    if magic == b"P5":
        pos += 1
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
        need = w * h * dtype.itemsize
        if len(data) - pos < need:
            raise InputError(f"PGM pixel data truncated ({len(data) - pos} of {need} bytes)", str(path))
        px = np.frombuffer(data, dtype=dtype, count=w * h, offset=pos).reshape(h, w)
    elif magic == b"P2":
        values = data[pos:].split()
        if len(values) < w * h:
            raise InputError("PGM pixel data truncated", str(path))
        px = np.array([int(v) for v in values[: w * h]], dtype=np.int64).reshape(h, w)
    else:
        raise InputError(f"not a PGM image (magic {magic[:2]!r})", str(path))
    return px.astype(np.float64) / maxval


def _image_bytes(path: Path, max_cells: int) -> bytes:
    """An image file's bytes: a regular file (not /dev/zero) of at most 8 bytes per allowed cell."""
    limit = 8 * max_cells + (1 << 20)  # a P2 PGM spends up to 6 characters on a pixel
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise InputError("map image is not a regular file (a device, FIFO or socket)", str(path))
        with open(path, "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise InputError(f"cannot read map image: {exc.strerror}", str(path)) from None
    if len(data) > limit:
        raise InputError(f"map image larger than {limit} bytes (limits.max_cells {max_cells})", str(path))
    return data


def _read_image(path: Path, mode: str, max_cells: int = MAX_CELLS) -> tuple[np.ndarray, np.ndarray | None]:
    """(shade in [0, 1], alpha in [0, 1] or None) of an image, as map_io computes the shade."""
    data = _image_bytes(path, max_cells)
    if data[:2] in (b"P5", b"P2"):
        return _read_pnm(data, path, max_cells), None
    size = _header_size(data, path)
    if size is None:
        raise InputError("cannot decode map image", str(path))
    _check_cells(*size, max_cells, path)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError("cannot decode map image", str(path))
    _check_cells(img.shape[1], img.shape[0], max_cells, path)  # the decoder's size, if the header lied
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    img = img.astype(np.float64) / scale
    if img.ndim == 2:
        return img, None
    colour = img[:, :, :3]
    alpha = img[:, :, 3] if img.shape[2] == 4 else None
    if mode == "trinary" and alpha is not None:
        # map_io averages the inverted alpha in with the colour channels in trinary mode
        return (colour.sum(axis=2) + (1.0 - alpha)) / 4.0, alpha
    return colour.mean(axis=2), alpha


def _field(doc: dict[str, Any], key: str, path: Path) -> Any:
    if key not in doc:
        raise InputError(f"map YAML has no '{key}'", str(path))
    return doc[key]


UNKNOWN_PIXEL = 205  # what map_saver writes for an unknown cell


def unknown_pixel_warning(
    shade: np.ndarray, negate: int, free_thresh: float, occupied_thresh: float
) -> str | None:
    """A trinary map whose thresholds load map_saver's unknown pixels (205) as free or occupied: one line
    saying how many and why, as nav2's map_io reads them (occ = (255 - p) / 255, or p / 255 if negated)."""
    p = UNKNOWN_PIXEL
    occ = p / 255.0 if negate else (255.0 - p) / 255.0
    formula = f"{p}/255" if negate else f"(255 - {p})/255"
    if occ < free_thresh:
        reads, why = "free", f"occ = {formula} = {occ:.3f} < free_thresh {free_thresh:g}"
    elif occupied_thresh < occ:
        reads, why = "occupied", f"occ = {formula} = {occ:.3f} > occupied_thresh {occupied_thresh:g}"
    else:
        return None
    n = int(np.count_nonzero(np.rint(shade * 255.0) == p))
    if n == 0:
        return None
    return (
        f"trinary map: its {n:,} unknown pixels ({p}) load as {reads}, as nav2's map_io loads them ({why}); "
        f"its scores count them as {reads} cells"
    )


def _cells(
    shade: np.ndarray,
    alpha: np.ndarray | None,
    mode: str,
    negate: int,
    free_thresh: float,
    occupied_thresh: float,
) -> np.ndarray:
    """The image's pixels as OccupancyGrid values by map_io's rules for ``mode`` (rows as in the image)."""
    occ = shade if negate else 1.0 - shade
    cells = np.full(shade.shape, -1, dtype=np.int8)
    if mode == "trinary":
        cells[occ < free_thresh] = 0
        cells[occupied_thresh < occ] = 100
    elif mode == "scale":
        scaled = np.rint((occ - free_thresh) / (occupied_thresh - free_thresh) * 100.0)
        cells = np.clip(scaled, -1, 100).astype(np.int8)
        cells[occ < free_thresh] = 0
        cells[occupied_thresh < occ] = 100
        if alpha is not None:
            cells[alpha < 1.0] = -1
    else:
        pct = np.round(shade * 255.0)
        cells[(pct >= 0) & (pct <= 100)] = pct[(pct >= 0) & (pct <= 100)].astype(np.int8)
    return cells


def load_map(yaml_path: str | Path, max_cells: int = MAX_CELLS, warnings: list[str] | None = None) -> Grid:
    """Load a nav2 map (YAML + image) into a :class:`Grid`, following map_io's rules for every mode.

    An image of more than ``max_cells`` pixels (``limits.max_cells``) is refused before it is decoded.
    ``warnings``: gets :func:`unknown_pixel_warning`'s line when it has one.
    """
    yaml_path = Path(yaml_path)
    try:
        doc = yamlsafe.load_file(yaml_path)
    except yamlsafe.YamlError as exc:
        raise InputError(f"map YAML: {exc}", str(yaml_path)) from None
    if not isinstance(doc, dict):
        raise InputError("map YAML must be a mapping", str(yaml_path))
    try:
        resolution = float(_field(doc, "resolution", yaml_path))
        origin = [float(v) for v in _field(doc, "origin", yaml_path)]
        negate = int(doc.get("negate", 0))
        occupied_thresh = float(doc.get("occupied_thresh", 0.65))
        free_thresh = float(doc.get("free_thresh", 0.25))
    except (TypeError, ValueError):
        raise InputError("map YAML has a non-numeric field", str(yaml_path)) from None
    mode = str(doc.get("mode", "trinary")).lower()
    if mode not in ("trinary", "scale", "raw"):
        raise InputError(f"unknown map mode {mode!r}", str(yaml_path))
    if len(origin) != 3 or not all(math.isfinite(v) for v in origin) or not resolution > 0:
        raise InputError("map YAML needs resolution > 0 and origin [x, y, yaw]", str(yaml_path))
    image = Path(str(_field(doc, "image", yaml_path)))
    if not image.is_absolute():
        image = yaml_path.parent / image
    shade, alpha = _read_image(image, mode, max_cells)
    cells = _cells(shade, alpha, mode, negate, free_thresh, occupied_thresh)
    unknown_free = mode == "trinary" and unknown_pixel_warning(shade, negate, free_thresh, occupied_thresh)
    if warnings is not None and unknown_free:
        warnings.append(unknown_free)
    return Grid(np.ascontiguousarray(cells[::-1]), resolution, (origin[0], origin[1], origin[2]))


def map_yaml_text(grid: Grid, image_name: str) -> str:
    """The YAML :func:`save_map` writes, as text (for exports that bundle it)."""
    ox, oy, oyaw = (float(v) for v in grid.origin)
    return (
        f"image: {image_name}\n"
        "mode: trinary\n"
        f"resolution: {_num(grid.resolution)}\n"
        f"origin: [{_num(ox)}, {_num(oy)}, {_num(oyaw)}]\n"
        "negate: 0\n"
        f"occupied_thresh: {YAML_OCCUPIED_THRESH}\n"
        f"free_thresh: {YAML_FREE_THRESH}\n"
    )
