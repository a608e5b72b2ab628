"""A local causal graph as an adjacency image (``/lcg/image``) and back. No rclpy import.

Layout (``rgb8``): one cell of ``cell`` x ``cell`` pixels per adjacency entry, rows = the N
next-state variables, columns = the N + M inputs (state variables, then action variables),
separated by 1-pixel grid lines (``GRID``) with a grid line around the whole image, so an
N x (N+M) graph is ``N * cell + 1`` pixels high and ``(N + M) * cell + 1`` wide. An edge
fills its cell with ``STATE_EDGE`` (state input) or ``ACTION_EDGE`` (action input), a
non-edge with ``BACKGROUND`` (white): dark cells are edges.

The per-code graphs (``/lcg/codes/image``) are a mosaic of such tiles in code order, row by
row, ``ceil(sqrt(K))`` tiles per row, ``GAP`` pixels of ``GAP_COLOUR`` between tiles.

:func:`render` / :func:`read` convert between adjacency and pixels, :func:`to_raw` /
:func:`pixels_of` between pixels and the fields of a ``sensor_msgs/Image`` (any object with
``height``, ``width``, ``encoding``, ``step`` and ``data``: an rclpy message or one decoded
by mcap_ros2). :func:`read` accepts only exact renderings and says what is wrong otherwise.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

CELL = 8  # pixels per cell, including its top/left grid line
GRID = (190, 190, 190)
BACKGROUND = (255, 255, 255)
STATE_EDGE = (31, 119, 180)
ACTION_EDGE = (214, 39, 40)
GAP = 4
GAP_COLOUR = (96, 96, 96)
ENCODING = "rgb8"
_BG = np.array(BACKGROUND, dtype=np.uint8)
_GRID = np.array([GRID], dtype=np.uint8)


@dataclass(frozen=True)
class RawImage:
    """The fields of a ``sensor_msgs/Image`` (row-major, no padding)."""

    height: int
    width: int
    encoding: str
    step: int
    data: bytes


def _check_cell(cell: int) -> None:
    if int(cell) < 2:
        raise ValueError(f"cell must be >= 2 pixels, got {cell}")


def _interior(count: int, cell: int) -> np.ndarray:
    """Pixel indices of the cells' interiors along one axis (grid lines left out)."""
    return (np.arange(count)[:, None] * cell + 1 + np.arange(cell - 1)[None, :]).ravel()


def _edge_colours(rows: int, cols: int) -> np.ndarray:
    """Edge colour of every cell ``[rows, cols, 3]`` (action columns are the last ones)."""
    action = np.arange(cols) >= rows
    return (
        np.where(action[None, :, None], ACTION_EDGE, STATE_EDGE)
        .astype(np.uint8)
        .repeat(rows, axis=0)
    )


def render(adjacency: np.ndarray, cell: int = CELL) -> np.ndarray:
    """Pixels ``uint8 [N * cell + 1, (N+M) * cell + 1, 3]`` of an adjacency ``[N, N+M]``."""
    _check_cell(cell)
    adj = np.asarray(adjacency)
    if adj.ndim != 2 or adj.shape[0] < 1 or adj.shape[1] < adj.shape[0]:
        raise ValueError(f"adjacency must be [N, N+M] with N >= 1, got shape {adj.shape}")
    adj = adj.astype(bool)
    rows, cols = adj.shape
    colours = np.where(adj[..., None], _edge_colours(rows, cols), _BG)
    palette = np.concatenate([_GRID, colours.reshape(-1, 3)]).ravel()
    return palette[_pixel_bytes(rows, cols, int(cell))]  # a flat byte gather: fast


@functools.lru_cache(maxsize=16)
def _pixel_cells(rows: int, cols: int, cell: int) -> np.ndarray:
    """Per pixel: 0 on a grid line, else 1 + the row-major index of its cell."""

    def axis(count: int) -> tuple[np.ndarray, np.ndarray]:
        px = np.arange(count * cell + 1)
        return px // cell, (px % cell != 0) & (px < count * cell)

    r, r_in = axis(rows)
    c, c_in = axis(cols)
    index = np.where(r_in[:, None] & c_in[None, :], 1 + r[:, None] * cols + c[None, :], 0)
    index.setflags(write=False)
    return index


@functools.lru_cache(maxsize=16)
def _pixel_bytes(rows: int, cols: int, cell: int) -> np.ndarray:
    """Per pixel byte ``[H, W, 3]``: its index in the flat (r, g, b) palette of :func:`render`."""
    index = 3 * _pixel_cells(rows, cols, cell)[..., None] + np.arange(3)
    index.setflags(write=False)
    return index


def read(pixels: np.ndarray, cell: int = CELL) -> np.ndarray:
    """Adjacency ``bool [N, N+M]`` of an image made by :func:`render` (``ValueError`` naming
    the first problem for anything else)."""
    _check_cell(cell)
    img = np.asarray(pixels)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected uint8 pixels [H, W, 3], got {img.dtype} {img.shape}")
    h, w, _ = img.shape
    if h < cell + 1 or (h - 1) % cell or (w - 1) % cell:
        raise ValueError(f"a {h} x {w} image is not a grid of {cell}-pixel cells")
    rows, cols = (h - 1) // cell, (w - 1) // cell
    if cols < rows:
        raise ValueError(f"{rows} rows but only {cols} columns: not an N x (N+M) graph")
    lines = np.arange(0, h, cell), np.arange(0, w, cell)
    if not (np.all(img[lines[0]] == GRID) and np.all(img[:, lines[1]] == GRID)):
        raise ValueError("grid lines missing: not an adjacency image of this cell size")
    inner = img[np.ix_(_interior(rows, cell), _interior(cols, cell))]
    inner = inner.reshape(rows, cell - 1, cols, cell - 1, 3)
    first = inner[:, :1, :, :1, :]
    if not np.all(inner == first):
        r, c = np.argwhere(~np.all(inner == first, axis=(1, 3, 4)))[0]
        raise ValueError(f"cell ({r}, {c}) is not one colour")
    first = first[:, 0, :, 0, :]
    edge = np.all(first == _edge_colours(rows, cols), axis=-1)
    empty = np.all(first == _BG, axis=-1)
    if not np.all(edge | empty):
        r, c = np.argwhere(~(edge | empty))[0]
        colour = tuple(int(x) for x in first[r, c])
        raise ValueError(f"cell ({r}, {c}) has colour {colour}: neither edge nor empty")
    return edge


def _tiles(count: int) -> tuple[int, int]:
    """Tiles per row and number of tile rows of a mosaic of ``count`` graphs."""
    across = max(1, math.ceil(math.sqrt(count)))
    return across, max(1, math.ceil(count / across))


def render_mosaic(graphs: np.ndarray, cell: int = CELL) -> np.ndarray:
    """Pixels of the mosaic of ``graphs [K, N, N+M]`` (K >= 1), tiles in code order."""
    g = np.asarray(graphs)
    if g.ndim != 3 or g.shape[0] < 1:
        raise ValueError(f"graphs must be [K, N, N+M] with K >= 1, got shape {g.shape}")
    tiles = [render(x, cell) for x in g]
    th, tw, _ = tiles[0].shape
    across, down = _tiles(len(tiles))
    img = np.empty((down * th + (down - 1) * GAP, across * tw + (across - 1) * GAP, 3), np.uint8)
    img[:] = GAP_COLOUR
    for k, tile in enumerate(tiles):
        y, x = divmod(k, across)
        img[y * (th + GAP) : y * (th + GAP) + th, x * (tw + GAP) : x * (tw + GAP) + tw] = tile
    return img


def read_mosaic(pixels: np.ndarray, count: int, cell: int = CELL) -> np.ndarray:
    """The ``count`` graphs ``bool [K, N, N+M]`` of a mosaic made by :func:`render_mosaic`."""
    img = np.asarray(pixels)
    if count < 1 or img.ndim != 3:
        raise ValueError(f"need count >= 1 and pixels [H, W, 3], got {count}, {img.shape}")
    across, down = _tiles(count)
    th, rem_h = divmod(img.shape[0] - (down - 1) * GAP, down)
    tw, rem_w = divmod(img.shape[1] - (across - 1) * GAP, across)
    if rem_h or rem_w or th < 1 or tw < 1:
        raise ValueError(f"a {img.shape[0]} x {img.shape[1]} image is no mosaic of {count} tiles")
    out = []
    for k in range(across * down):
        y, x = divmod(k, across)
        tile = img[y * (th + GAP) : y * (th + GAP) + th, x * (tw + GAP) : x * (tw + GAP) + tw]
        if k < count:
            out.append(read(tile, cell))
        elif not np.all(tile == np.array(GAP_COLOUR, np.uint8)):
            raise ValueError(f"tile {k} of a mosaic of {count} tiles is not empty")
    return np.stack(out)


def to_raw(pixels: np.ndarray) -> RawImage:
    """The ``sensor_msgs/Image`` fields of ``uint8 [H, W, 3]`` pixels (``rgb8``)."""
    img = np.ascontiguousarray(pixels, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected pixels [H, W, 3], got {img.shape}")
    h, w, _ = img.shape
    return RawImage(height=h, width=w, encoding=ENCODING, step=3 * w, data=img.tobytes())


def pixels_of(msg: object) -> np.ndarray:
    """``uint8 [H, W, 3]`` pixels of an ``rgb8`` image message (``ValueError`` otherwise)."""
    try:
        h, w = int(msg.height), int(msg.width)  # type: ignore[attr-defined]
        encoding, step = str(msg.encoding), int(msg.step)  # type: ignore[attr-defined]
        raw = msg.data  # type: ignore[attr-defined]
    except AttributeError as exc:
        raise ValueError(f"not an image message: {exc}") from None
    if encoding != ENCODING:
        raise ValueError(f"image encoding {encoding!r}, expected {ENCODING!r}")
    if step != 3 * w:
        raise ValueError(f"image step {step} != 3 * width {w}")
    data = np.frombuffer(bytes(raw), dtype=np.uint8) if not isinstance(raw, np.ndarray) else raw
    if data.size != h * step:
        raise ValueError(f"image data has {data.size} bytes, expected {h * step}")
    return data.astype(np.uint8, copy=False).reshape(h, w, 3)


def decode(msg: object, cell: int = CELL) -> np.ndarray:
    """Adjacency ``bool [N, N+M]`` carried by an ``/lcg/image`` message."""
    return read(pixels_of(msg), cell)
