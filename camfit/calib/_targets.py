"""Calibration targets whose corners carry stable integer ids: the board spec (``parse_target``), each board's
object points by id, its detection in one image and over many (``detect_targets``), and a printable render at true
scale (``render_target``, ``write_target``).

Specs (COLSxROWS everywhere, lengths in metres):

- ``chessboard:COLSxROWS:SQUARE``: COLS × ROWS inner corners (``board_object_points``, OpenCV's order);
- ``charuco:SQUARES_XxSQUARES_Y:SQUARE:MARKER:DICT[:inverted]``: OpenCV's ChArUco board (ids of
  ``cv2.aruco.CharucoBoard.getChessboardCorners``), ``inverted`` for a white-on-black print;
- ``aprilgrid:COLSxROWS:TAG:SPACING_RATIO``: Kalibr's AprilGrid of AprilTag 36h11 with a 2-bit black border, 4
  corners per tag numbered as Kalibr numbers them (tag 0 at the bottom left, y up, point r·2·COLS + c);
- ``circles:COLSxROWS:SPACING[:asymmetric]``: OpenCV's circle grids (``cv2.findCirclesGrid``), the object points
  of OpenCV's calibration sample.

Convention: a board's print frame has its origin at the pattern's top-left corner, x right and y down, in metres;
a render at ``dpi`` with ``margin`` metres of paper puts the print point (x, y) at the OpenCV pixel
((margin + x)·dpi/0.0254 − 0.5, (margin + y)·dpi/0.0254 − 0.5).
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from typing import NamedTuple

import numpy as np
from jaxtyping import Float, Int

from ._calibrate import board_object_points

METRES_PER_INCH = 0.0254
# cv2.cornerSubPix's window and stopping rule as camfit's chessboard detection (``_views.detect_views``) has them.
_CHESS_SUBPIX = ((11, 11), 30, 0.001)
# Kalibr drops an AprilGrid tag with a corner nearer the image border than this (its minBorderDistance, px).
_APRIL_MIN_BORDER = 4.0
# OpenCV's gen_pattern.py draws circles of radius spacing / 5.
_CIRCLE_RADIUS_RATE = 5.0

FORMS = {
    "chessboard": "chessboard:COLSxROWS:SQUARE (e.g. chessboard:9x6:0.025)",
    "charuco": "charuco:SQUARES_XxSQUARES_Y:SQUARE:MARKER:DICT[:inverted] (e.g. charuco:5x7:0.04:0.03:DICT_5X5_100)",
    "aprilgrid": "aprilgrid:COLSxROWS:TAG:SPACING_RATIO (e.g. aprilgrid:6x6:0.088:0.3)",
    "circles": "circles:COLSxROWS:SPACING[:asymmetric] (e.g. circles:4x11:0.02:asymmetric)",
}


class Shapes(NamedTuple):
    """What a board prints, in its print frame (metres): ``size`` (width, height) of the pattern, black
    ``rects`` (R, 4) as x0, y0, x1, y1 (disjoint), black ``circles`` (K, 3) as cx, cy, radius."""

    size: tuple
    rects: np.ndarray
    circles: np.ndarray


def _gray(image) -> np.ndarray:
    """``image`` as one 8-bit grey channel (BGR and BGRA are converted as cv2.imread's colour images)."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.ndim != 2:
        raise ValueError(f"argument `image` must be an (H, W) or (H, W, 3) image, got shape {img.shape}.")
    return img if img.dtype == np.uint8 else np.clip(img, 0, 255).astype(np.uint8)


def _found(ids, pixels) -> tuple[np.ndarray, np.ndarray]:
    """(ids (n,) int64, pixels (n, 2) float64) sorted by id; empty when nothing was found."""
    if ids is None or len(ids) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2))
    ids = np.asarray(ids, np.int64).ravel()
    pixels = np.asarray(pixels, np.float64).reshape(-1, 2)
    order = np.argsort(ids, kind="stable")
    return ids[order], pixels[order]


def _row_runs(cells: np.ndarray, x0: float, y0: float, cell: float) -> list:
    """Black rectangles of a 0/1 cell image (1 = black) placed at (x0, y0) with cells ``cell`` wide, one per run
    of a row (so a vector print has no seams between a run's cells)."""
    out = []
    for i, row in enumerate(np.asarray(cells, bool)):
        padded = np.concatenate([[False], row, [False]])
        edges = np.flatnonzero(padded[1:] != padded[:-1])
        for a, b in zip(edges[::2], edges[1::2]):
            out.append((x0 + a * cell, y0 + i * cell, x0 + b * cell, y0 + (i + 1) * cell))
    return out


@dataclasses.dataclass(frozen=True)
class _Target:
    """A board: its spec, object points by id and print layout; subclasses detect it."""

    spec: str

    @property
    def ids(self) -> Int[np.ndarray, " N"]:
        return np.arange(len(self.object_points))

    @property
    def inverted(self) -> bool:
        return False


@dataclasses.dataclass(frozen=True)
class ChessboardTarget(_Target):
    """A chessboard of ``cols`` × ``rows`` inner corners, ``square`` metres; seen whole or not at all."""

    cols: int
    rows: int
    square: float

    @property
    def object_points(self) -> Float[np.ndarray, "N 3"]:
        return board_object_points(self.cols, self.rows, self.square)

    def print_points(self) -> Float[np.ndarray, "N 2"]:
        return self.object_points[:, :2] + self.square

    def shapes(self) -> Shapes:
        s = self.square
        rects = [(c * s, r * s, (c + 1) * s, (r + 1) * s)
                 for r in range(self.rows + 1) for c in range(self.cols + 1) if (r + c) % 2 == 0]
        return Shapes(((self.cols + 1) * s, (self.rows + 1) * s), np.array(rects), np.zeros((0, 3)))

    def detect(self, image) -> tuple[Int[np.ndarray, " n"], Float[np.ndarray, "n 2"]]:
        """OpenCV's detector (adaptive threshold, normalised image), then cornerSubPix 11×11."""
        import cv2

        img = _gray(image)
        found, c = cv2.findChessboardCorners(img, (self.cols, self.rows),
                                             cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:
            return _found(None, None)
        win, iters, eps = _CHESS_SUBPIX
        c = cv2.cornerSubPix(img, c, win, (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, iters, eps))
        return _found(self.ids, c)


def _aruco_dictionary(name: str, spec: str):
    """cv2.aruco's predefined dictionary ``name`` (``DICT_5X5_100``, ``5x5_100``, ``APRILTAG_36h11`` …)."""
    import cv2

    key = name.upper()
    key = key if key.startswith("DICT_") else "DICT_" + key
    if not hasattr(cv2.aruco, key) or not key.startswith("DICT_"):
        names = sorted({n for n in dir(cv2.aruco) if n.startswith("DICT_") and n == n.upper()})
        raise ValueError(f"board spec {spec!r}: {name!r} is not a cv2.aruco dictionary (one of {', '.join(names)}).")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, key))


@dataclasses.dataclass(frozen=True)
class CharucoTarget(_Target):
    """OpenCV's ChArUco board of ``squares_x`` × ``squares_y`` squares, ``square`` and ``marker`` metres, markers
    of the cv2.aruco dictionary ``dictionary``; ``inverted``: printed white on black. Seen in part."""

    squares_x: int
    squares_y: int
    square: float
    marker: float
    dictionary: str
    is_inverted: bool = False

    @property
    def inverted(self) -> bool:
        return self.is_inverted

    def board(self):
        import cv2

        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square, self.marker,
                                      _aruco_dictionary(self.dictionary, self.spec))

    @property
    def object_points(self) -> Float[np.ndarray, "N 3"]:
        return np.asarray(self.board().getChessboardCorners(), np.float64).reshape(-1, 3)

    def print_points(self) -> Float[np.ndarray, "N 2"]:
        return self.object_points[:, :2]

    def shapes(self) -> Shapes:
        import cv2

        board = self.board()
        corners = np.asarray(board.getObjPoints(), np.float64)[:, :, :2]    # (M, 4, 2), corner 0 at the top left
        s, dic = self.square, board.getDictionary()
        white = {tuple((c.mean(0) // s).astype(int)) for c in corners}
        rects = [(c * s, r * s, (c + 1) * s, (r + 1) * s) for r in range(self.squares_y)
                 for c in range(self.squares_x) if (c, r) not in white]
        n = dic.markerSize + 2
        for mid, c in zip(np.asarray(board.getIds()).ravel(), corners):
            cells = cv2.aruco.generateImageMarker(dic, int(mid), n, borderBits=1) == 0
            rects += _row_runs(cells, c[0, 0], c[0, 1], self.marker / n)
        return Shapes((self.squares_x * s, self.squares_y * s), np.array(rects), np.zeros((0, 3)))

    def detect(self, image) -> tuple[Int[np.ndarray, " n"], Float[np.ndarray, "n 2"]]:
        """cv2.aruco.CharucoDetector (its own cornerSubPix on the interpolated corners); an inverted print is
        detected in the inverted image."""
        import cv2

        img = _gray(image)
        img = 255 - img if self.inverted else img
        corners, ids, _, _ = cv2.aruco.CharucoDetector(self.board()).detectBoard(img)
        return _found(ids, corners)


@dataclasses.dataclass(frozen=True)
class AprilGridTarget(_Target):
    """Kalibr's AprilGrid: ``cols`` × ``rows`` AprilTags 36h11 (2-bit black border) ``tag`` metres wide, ``spacing``
    × ``tag`` apart, with black squares where the gaps cross. Points and ids as Kalibr's
    ``GridCalibrationTargetAprilgrid``: origin at tag 0's bottom-left corner, y up, point r·2·cols + c of the
    2·rows × 2·cols grid. Seen in part."""

    cols: int
    rows: int
    tag: float
    spacing: float

    @property
    def object_points(self) -> Float[np.ndarray, "N 3"]:
        r, c = np.divmod(np.arange(4 * self.cols * self.rows), 2 * self.cols)
        pitch = (1 + self.spacing) * self.tag
        return np.column_stack([(c // 2) * pitch + (c % 2) * self.tag, (r // 2) * pitch + (r % 2) * self.tag,
                                np.zeros(len(r))])

    def size(self) -> tuple[float, float]:
        pitch, gap = (1 + self.spacing) * self.tag, self.spacing * self.tag
        return self.cols * pitch + gap, self.rows * pitch + gap

    def print_points(self) -> Float[np.ndarray, "N 2"]:
        gap, height = self.spacing * self.tag, self.size()[1]
        return np.column_stack([self.object_points[:, 0] + gap, height - gap - self.object_points[:, 1]])

    def tag_corner_ids(self, tag_ids) -> Int[np.ndarray, "T 4"]:
        """The point ids of each tag's corners in cv2.aruco's corner order. OpenCV's 36h11 marker is Kalibr's tag
        turned by 180° (Kalibr's generator turns the code matrix by np.rot90(·, 2)), so aruco's top-left corner is
        Kalibr's bottom right: corners (BR, BL, TL, TR) of the tag, y up."""
        tr, tc = np.divmod(np.asarray(tag_ids, np.int64), self.cols)
        base = tr * 4 * self.cols + tc * 2
        return np.stack([base + 1, base, base + 2 * self.cols, base + 2 * self.cols + 1], -1)

    def _dictionary(self):
        return _aruco_dictionary("APRILTAG_36h11", self.spec)

    def shapes(self) -> Shapes:
        import cv2

        dic, pitch, gap = self._dictionary(), (1 + self.spacing) * self.tag, self.spacing * self.tag
        width, height = self.size()
        rects = [(i * pitch, height - (j * pitch + gap), i * pitch + gap, height - j * pitch)
                 for j in range(self.rows + 1) for i in range(self.cols + 1)]
        n = dic.markerSize + 4
        for t in range(self.cols * self.rows):
            tr, tc = divmod(t, self.cols)
            cells = cv2.aruco.generateImageMarker(dic, t, n, borderBits=2)[::-1, ::-1] == 0
            x0, y_top = gap + tc * pitch, height - gap - tr * pitch - self.tag
            rects += _row_runs(cells, x0, y_top, self.tag / n)
        return Shapes((width, height), np.array(rects), np.zeros((0, 3)))

    def detect(self, image) -> tuple[Int[np.ndarray, " n"], Float[np.ndarray, "n 2"]]:
        """cv2.aruco's 36h11 detector with a 2-bit border and its line fit of the tag's sides, then cornerSubPix
        in a window inside the clean cross where a tag's corner meets its corner square, dropping a corner that
        moved out of its window, tags near the border and tags not on the grid, as Kalibr does. (Kalibr's 2 × 2
        window and √1.5 px limit presume the AprilTag library's corners, a pixel finer than aruco's.) The same tag
        twice is a ValueError (a stray tag, as in Kalibr)."""
        import cv2

        img = _gray(image)
        params = cv2.aruco.DetectorParameters()
        params.markerBorderBits = 2
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_CONTOUR
        corners, tags, _ = cv2.aruco.ArucoDetector(self._dictionary(), params).detectMarkers(img)
        if tags is None or len(tags) == 0:
            return _found(None, None)
        tags, corners = np.asarray(tags).ravel(), np.asarray(corners, np.float32).reshape(-1, 4, 2)
        h, w = img.shape
        inside = np.all((corners >= _APRIL_MIN_BORDER) & (corners <= np.array([w, h]) - _APRIL_MIN_BORDER), (1, 2))
        keep = (tags < self.cols * self.rows) & inside
        tags, corners = tags[keep], corners[keep]
        uniq, counts = np.unique(tags, return_counts=True)
        if np.any(counts > 1):
            raise ValueError(f"AprilTag {int(uniq[counts > 1][0])} is seen twice in the image (a stray tag not on "
                             "the board?).")
        if not len(tags):
            return _found(None, None)
        refined, half = zip(*(self._refine(img, q) for q in corners))
        refined = np.concatenate(refined)
        moved = np.max(np.abs(refined - corners.reshape(-1, 2)), -1) < np.repeat(half, 4)
        return _found(self.tag_corner_ids(tags).ravel()[moved], refined[moved])

    def _refine(self, img: np.ndarray, quad: np.ndarray) -> tuple[np.ndarray, int]:
        """(cornerSubPix of a tag's 4 corners, its half-window): 0.4 × the clean cross's arm (the smaller of the
        gap and the 2-bit border, from the quad's mean side in pixels), at least 2 px."""
        import cv2

        side = float(np.mean(np.linalg.norm(quad - np.roll(quad, 1, 0), axis=-1)))
        half = max(int(0.4 * min(self.spacing, 2.0 / (self._dictionary().markerSize + 4)) * side), 2)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, _CHESS_SUBPIX[1], _CHESS_SUBPIX[2])
        return cv2.cornerSubPix(img, quad.reshape(-1, 1, 2).copy(), (half, half), (-1, -1), crit).reshape(-1, 2), half


@dataclasses.dataclass(frozen=True)
class CircleGridTarget(_Target):
    """OpenCV's grid of ``cols`` × ``rows`` black circles ``spacing`` metres apart (``asymmetric``: OpenCV's
    asymmetric grid, rows offset by half a period); object points as OpenCV's calibration sample. Seen whole or
    not at all."""

    cols: int
    rows: int
    spacing: float
    asymmetric: bool = False

    @property
    def object_points(self) -> Float[np.ndarray, "N 3"]:
        i, j = np.divmod(np.arange(self.cols * self.rows), self.cols)
        x = (2 * j + i % 2) if self.asymmetric else j
        return np.column_stack([x * self.spacing, i * self.spacing, np.zeros(len(i))])

    def print_points(self) -> Float[np.ndarray, "N 2"]:
        return self.object_points[:, :2] + self.spacing

    def shapes(self) -> Shapes:
        p = self.print_points()
        r = self.spacing / _CIRCLE_RADIUS_RATE
        size = (float(p[:, 0].max()) + self.spacing, float(p[:, 1].max()) + self.spacing)
        return Shapes(size, np.zeros((0, 4)), np.column_stack([p, np.full(len(p), r)]))

    def detect(self, image) -> tuple[Int[np.ndarray, " n"], Float[np.ndarray, "n 2"]]:
        """cv2.findCirclesGrid with OpenCV's blob detector, its largest blob raised to a quarter of the image
        (the default, 5000 px², misses the circles of a close view)."""
        import cv2

        img = _gray(image)
        params = cv2.SimpleBlobDetector_Params()
        params.maxArea = img.size / 4.0
        flags = cv2.CALIB_CB_ASYMMETRIC_GRID if self.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
        found, c = cv2.findCirclesGrid(img, (self.cols, self.rows), flags=flags,
                                       blobDetector=cv2.SimpleBlobDetector_create(params))
        return _found(self.ids, c) if found else _found(None, None)


Target = ChessboardTarget | CharucoTarget | AprilGridTarget | CircleGridTarget


def _bad_spec(spec: str, why: str, kind: str | None = None) -> ValueError:
    forms = FORMS[kind] if kind in FORMS else "; ".join(FORMS.values())
    return ValueError(f"board spec {spec!r} does not parse: {why}; the form is {forms}.")


def _grid(text: str, spec: str, kind: str, least: int) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)[xX](\d+)", text)
    if not m:
        raise _bad_spec(spec, f"{text!r} is not COLSxROWS (two whole numbers)", kind)
    a, b = int(m.group(1)), int(m.group(2))
    if min(a, b) < least:
        raise _bad_spec(spec, f"{text!r} must be at least {least}x{least}", kind)
    return a, b


def _length(text: str, spec: str, kind: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise _bad_spec(spec, f"the {what} {text!r} is not a positive number", kind)
    return v


def parse_target(spec: str) -> Target:
    """The board of a spec string (the module's docstring lists the forms); a ValueError naming the spec and its
    valid form when it does not parse."""
    if not isinstance(spec, str):
        raise ValueError(f"argument `spec` must be a board spec string, got {type(spec).__name__}.")
    kind, *parts = spec.strip().split(":")
    kind = kind.lower()
    counts = {"chessboard": (2, 2), "charuco": (4, 5), "aprilgrid": (3, 3), "circles": (2, 3)}
    if kind not in counts:
        raise _bad_spec(spec, f"{kind!r} is not a board kind (chessboard, charuco, aprilgrid, circles)")
    lo, hi = counts[kind]
    if not lo <= len(parts) <= hi:
        raise _bad_spec(spec, f"{kind} takes {lo if lo == hi else f'{lo} or {hi}'} fields after the kind, "
                              f"got {len(parts)}", kind)
    if kind == "chessboard":
        return ChessboardTarget(spec, *_grid(parts[0], spec, kind, 2), _length(parts[1], spec, kind, "square"))
    if kind == "circles":
        if len(parts) == 3 and parts[2].lower() != "asymmetric":
            raise _bad_spec(spec, f"the last field {parts[2]!r} must be `asymmetric`", kind)
        return CircleGridTarget(spec, *_grid(parts[0], spec, kind, 2), _length(parts[1], spec, kind, "spacing"),
                                len(parts) == 3)
    if kind == "aprilgrid":
        cols, rows = _grid(parts[0], spec, kind, 1)
        tag, ratio = _length(parts[1], spec, kind, "tag size"), _length(parts[2], spec, kind, "spacing ratio")
        if ratio > 1 or cols * rows > 587:
            raise _bad_spec(spec, "the spacing ratio must be in (0, 1] and the tags at most 587 (36h11's count)", kind)
        return AprilGridTarget(spec, cols, rows, tag, ratio)
    return _charuco(spec, parts)


def _charuco(spec: str, parts: list) -> CharucoTarget:
    kind = "charuco"
    sx, sy = _grid(parts[0], spec, kind, 2)
    square, marker = _length(parts[1], spec, kind, "square"), _length(parts[2], spec, kind, "marker")
    if marker >= square:
        raise _bad_spec(spec, f"the marker ({marker:g}) must be smaller than the square ({square:g})", kind)
    if len(parts) == 5 and parts[4].lower() != "inverted":
        raise _bad_spec(spec, f"the last field {parts[4]!r} must be `inverted`", kind)
    dic = _aruco_dictionary(parts[3], spec)
    if len(dic.bytesList) < sx * sy // 2:
        raise _bad_spec(spec, f"the board needs {sx * sy // 2} markers, the dictionary {parts[3]!r} has "
                              f"{len(dic.bytesList)}", kind)
    return CharucoTarget(spec, sx, sy, square, marker, parts[3], len(parts) == 5)


def _coverage(a0: float, a1: float, n: int) -> tuple[int, np.ndarray]:
    """(first pixel, the fraction of each pixel [i, i + 1) from it that the interval [a0, a1) covers)."""
    i0, i1 = max(int(math.floor(a0)), 0), min(int(math.ceil(a1)), n)
    edges = np.arange(i0, i1 + 1, dtype=np.float64)
    return i0, np.clip(np.minimum(edges[1:], a1) - np.maximum(edges[:-1], a0), 0.0, 1.0)


def _draw_circle(dark: np.ndarray, cx: float, cy: float, r: float, samples: int = 8) -> None:
    """Adds a disc's coverage of each pixel, by ``samples`` × ``samples`` points a pixel."""
    h, w = dark.shape
    x0, x1 = max(int(cx - r) - 1, 0), min(int(cx + r) + 2, w)
    y0, y1 = max(int(cy - r) - 1, 0), min(int(cy + r) + 2, h)
    sub = (np.arange(samples) + 0.5) / samples
    xs = (np.arange(x0, x1)[:, None] + sub).ravel() - cx
    ys = (np.arange(y0, y1)[:, None] + sub).ravel() - cy
    inside = (ys[:, None] ** 2 + xs[None, :] ** 2) <= r * r
    dark[y0:y1, x0:x1] += inside.reshape(y1 - y0, samples, x1 - x0, samples).mean((1, 3))


def render_target(target: Target, dpi: float = 300.0, margin: float = 0.01) -> np.ndarray:
    """The board printed at ``dpi`` with ``margin`` metres of paper around it, as an (H, W) uint8 image: each
    pixel's grey is its area not covered by black (exact for the rectangles, 8 × 8 samples for circles).
    A board point of print coordinates (x, y) metres lies at the OpenCV pixel ((margin + x)·dpi/0.0254 − 0.5,
    (margin + y)·dpi/0.0254 − 0.5)."""
    if not (dpi > 0 and margin >= 0):
        raise ValueError(f"arguments `dpi` and `margin` must be positive, got {dpi} and {margin}.")
    shapes = target.shapes()
    ppm = dpi / METRES_PER_INCH
    w, h = (int(round((2 * margin + s) * ppm)) for s in shapes.size)
    dark = np.zeros((h, w))
    for x0, y0, x1, y1 in (np.asarray(shapes.rects).reshape(-1, 4) + margin) * ppm:
        i, cx = _coverage(x0, x1, w)
        j, cy = _coverage(y0, y1, h)
        dark[j:j + len(cy), i:i + len(cx)] += cy[:, None] * cx[None, :]
    for cx, cy, r in np.asarray(shapes.circles).reshape(-1, 3):
        _draw_circle(dark, (cx + margin) * ppm, (cy + margin) * ppm, r * ppm)
    img = np.round(255.0 * (1.0 - np.clip(dark, 0.0, 1.0))).astype(np.uint8)
    return 255 - img if target.inverted else img


def write_target(target: Target, path: str, dpi: float = 300.0, margin: float = 0.01) -> tuple[int, int]:
    """Writes the board at true scale: ``.png`` (``render_target`` encoded by cv2, to print at ``dpi``), ``.pdf``
    or ``.svg`` (vector, by matplotlib, a page of the board's size plus ``margin``). Returns the page's (W, H) in
    pixels at ``dpi``."""
    import cv2

    ext = os.path.splitext(str(path))[1].lower()
    if ext not in (".png", ".pdf", ".svg"):
        raise ValueError(f"argument `path` {str(path)!r} must end in .png, .pdf or .svg.")
    if ext == ".png":
        img = render_target(target, dpi, margin)
        with open(path, "wb") as f:   # Python's open, so a place that cannot be written says why
            f.write(cv2.imencode(".png", img)[1].tobytes())
        return img.shape[1], img.shape[0]
    _write_vector(target, str(path), ext[1:], margin)
    ppm = dpi / METRES_PER_INCH
    return tuple(int(round((2 * margin + s) * ppm)) for s in target.shapes().size)


def _write_vector(target: Target, path: str, fmt: str, margin: float) -> None:
    """The board as a vector page (matplotlib, without pyplot): axes over the whole page in metres, y down."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    shapes = target.shapes()
    width, height = (s + 2 * margin for s in shapes.size)
    ink, paper = ("white", "black") if target.inverted else ("black", "white")
    fig = Figure(figsize=(width / METRES_PER_INCH, height / METRES_PER_INCH), facecolor=paper)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    ax.set_xlim(-margin, width - margin)
    ax.set_ylim(height - margin, -margin)
    for x0, y0, x1, y1 in np.asarray(shapes.rects).reshape(-1, 4):
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor=ink, edgecolor="none", antialiased=False))
    for cx, cy, r in np.asarray(shapes.circles).reshape(-1, 3):
        ax.add_patch(Circle((cx, cy), r, facecolor=ink, edgecolor="none"))
    fig.savefig(path, format=fmt, facecolor=paper)


def check_view_ids(ids, pixels, board_ids, where: str) -> tuple[Int[np.ndarray, " n"], Float[np.ndarray, "n 2"]]:
    """(ids (n,) int64, pixels (n, 2) float64) of one view at ``where`` (e.g. ``camera cam0, view 12``), checked:
    as many finite pixels as ids, every id on the board (``board_ids``) and none twice; else a ValueError naming
    the view and the id."""
    ids_a, pix = np.asarray(ids), np.asarray(pixels, np.float64)
    if ids_a.ndim != 1 or (ids_a.size and not np.all(ids_a == np.round(ids_a))):
        raise ValueError(f"{where}: the ids must be a list of whole numbers.")
    ids_a = ids_a.astype(np.int64)
    if pix.shape != (len(ids_a), 2) and not (pix.size == 0 and len(ids_a) == 0):
        raise ValueError(f"{where}: {len(ids_a)} ids but pixels of shape {pix.shape} (one [u, v] per id).")
    pix = pix.reshape(-1, 2)
    if not np.all(np.isfinite(pix)):
        raise ValueError(f"{where}: the pixel of id {int(ids_a[~np.all(np.isfinite(pix), 1)][0])} is not finite.")
    off = np.setdiff1d(ids_a, np.asarray(board_ids, np.int64))
    if off.size:
        raise ValueError(f"{where}: id {int(off[0])} is not on the board.")
    uniq, counts = np.unique(ids_a, return_counts=True)
    if np.any(counts > 1):
        raise ValueError(f"{where}: id {int(uniq[counts > 1][0])} appears {int(counts.max())} times.")
    return ids_a, pix


class TargetDetection(NamedTuple):
    """What ``detect_targets`` found: ``views`` {path: {"ids": [...], "pixels": [[u, v], ...]}} for every image
    where some of the board was found, ``image_size`` (W, H) of the first readable image (None if none),
    ``problems`` {path: reason} for every other path (unreadable, not an image, another size, board not found)."""

    views: dict
    image_size: tuple | None
    problems: dict


def _read_gray(path: str, size) -> tuple[np.ndarray | None, str | None]:
    """(the image in grey, None) or (None, why it cannot be used)."""
    import cv2

    if os.path.isdir(path):
        return None, "a folder, not an image"
    if not os.path.isfile(path):
        return None, "no such file"
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        return None, "not an image OpenCV can decode"
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        return None, f"{img.shape[1]}×{img.shape[0]} pixels, the others {size[0]}×{size[1]}: skipped"
    return img, None


def detect_targets(paths, target: Target, progress=None, image_size=None) -> TargetDetection:
    """``target`` in each image of ``paths`` (``target.detect``), each failure named and the run going on;
    ``progress(i, n, path)`` is called per image. A detection whose ids are off the board or repeated is a
    ValueError naming the image and the id (``check_view_ids``)."""
    views, problems = {}, {}
    size = tuple(image_size) if image_size is not None else None
    paths = [str(p) for p in paths]
    for k, p in enumerate(paths):
        img, why = _read_gray(p, size)
        if img is not None:
            size = size or (img.shape[1], img.shape[0])
            try:
                ids, pix = target.detect(img)
            except ValueError as err:
                raise ValueError(f"image {p!r}: {err}") from None
            if len(ids):
                ids, pix = check_view_ids(ids, pix, target.ids, f"image {p!r}")
                views[p] = {"ids": ids.tolist(), "pixels": pix.tolist()}
            else:
                why = f"board {target.spec!r} not found"
        if why:
            problems[p] = why
        if progress:
            progress(k + 1, len(paths), p)
    return TargetDetection(views, size, problems)
