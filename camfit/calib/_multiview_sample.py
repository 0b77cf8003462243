"""OpenCV's real multi-camera sessions (opencv_extra's ``multiview`` test data): detected asymmetric-circle-grid
points per camera and frame, read with plain ``json`` (``camfit/data/opencv_multiview/README.md``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np
from jaxtyping import Bool, Float, Int

from ._view_checks import duplicate_views

MULTIVIEW_SESSIONS = {
    "3cams-hetero": (("cam_7", "cam_4", "cam_8"), ((1920, 1080), (2048, 2048), (1920, 1080))),
    "3cams-one-line": (("cam_0", "cam_1", "cam_3"), ((1920, 1080), (1920, 1080), (1920, 1080))),
}
"""The sessions shipped: name → (camera names, image sizes (W, H)), as OpenCV's test_multiview_calib.cpp lists
them (cam_4 of 3cams-hetero is a fisheye camera; the others are pinhole)."""

BOARD_COLS, BOARD_ROWS, BOARD_SPACING = 8, 11, 0.04
"""The board of every session: OpenCV's asymmetric circle grid of 8 × 11 circles, 0.04 m (camfit's
``circles:8x11:0.04:asymmetric``)."""


class MultiviewSession(NamedTuple):
    """One session as ``calibrate_rig`` takes it: ``object_points`` (88, 3) in metres (OpenCV's
    genAsymmetricObjectPoints order), ``pixels`` (C, V, 88, 2) OpenCV pixels, NaN where the camera did not see the
    board, ``mask`` (C, V, 88), ``image_sizes`` one (W, H) per camera, ``camera_names``, ``frame_ids`` (V,) the
    frame number of each view (the frames at least one camera saw, in order)."""

    object_points: Float[np.ndarray, "88 3"]
    pixels: Float[np.ndarray, "C V 88 2"]
    mask: Bool[np.ndarray, "C V 88"]
    image_sizes: tuple
    camera_names: tuple
    frame_ids: Int[np.ndarray, " V"]


def sample_multiview(session: str) -> Path:
    """The folder of one of OpenCV's multi-camera sessions (``MULTIVIEW_SESSIONS``): ``cam_K.json`` per camera
    (OpenCV FileStorage JSON, ``frame_N`` → 176 floats x0 y0 x1 y1 …) and OpenCV's ``readme.txt``."""
    if session not in MULTIVIEW_SESSIONS:
        raise ValueError(f"session must be one of {', '.join(repr(s) for s in MULTIVIEW_SESSIONS)}; "
                         f"got {session!r}.")
    d = Path(__file__).resolve().parents[1] / "data" / "opencv_multiview" / session
    if not d.is_dir():
        raise FileNotFoundError(f"camfit's sample data folder {d} is missing: reinstall camfit.")
    return d


def load_opencv_points(path) -> dict[int, Float[np.ndarray, "88 2"]]:
    """One camera's points file: frame number → (88, 2) pixels (the file's float32 values, as cv2.FileStorage
    reads them, in float64), for the frames in the file (those the camera saw the whole board in)."""
    raw = json.loads(Path(path).read_text())
    out = {}
    for key, node in raw.items():
        if not key.startswith("frame_") or not isinstance(node, dict) or node.get("type_id") != "opencv-matrix":
            raise ValueError(f"{path}: {key!r} is not an OpenCV matrix node frame_N.")
        data = np.asarray(node["data"], np.float32).astype(np.float64)     # "dt": "f", as OpenCV reads it
        if data.size != 2 * BOARD_COLS * BOARD_ROWS:
            raise ValueError(f"{path}: {key} holds {data.size} values, not {2 * BOARD_COLS * BOARD_ROWS}.")
        out[int(key[len("frame_"):])] = data.reshape(-1, 2)
    return dict(sorted(out.items()))


def _asymmetric_board_points(cols: int = BOARD_COLS, rows: int = BOARD_ROWS,
                            spacing: float = BOARD_SPACING) -> Float[np.ndarray, "N 3"]:
    """OpenCV's genAsymmetricObjectPoints: for row i, column j, ((2j + i mod 2)·spacing, i·spacing, 0), row by row."""
    return np.array([((2 * j + i % 2) * spacing, i * spacing, 0.0) for i in range(rows) for j in range(cols)])


def multiview_session(session: str, *, drop_repeats: bool = False) -> MultiviewSession:
    """A session's cameras and views stacked for ``calibrate_rig`` (``MultiviewSession``).

    ``drop_repeats=True`` leaves out, per camera, each view that repeats an earlier view of that camera (the board
    held still: ``_view_checks.duplicate_views``, within ``DUPLICATE_PX``), which camfit's fits refuse, and then
    the frames no camera still sees."""
    names, sizes = MULTIVIEW_SESSIONS[session] if session in MULTIVIEW_SESSIONS else (None, None)
    d = sample_multiview(session)
    points = [load_opencv_points(d / f"{name}.json") for name in names]
    frames = np.array(sorted(set().union(*points)), np.int64)
    X = _asymmetric_board_points()
    pixels = np.full((len(names), len(frames), len(X), 2), np.nan)
    for c, pts in enumerate(points):
        for v, f in enumerate(frames):
            if f in pts:
                pixels[c, v] = pts[f]
    if drop_repeats:
        for c in range(len(names)):
            pixels[c, sorted({int(b) for _, b, _ in duplicate_views(pixels[c])})] = np.nan
        kept = np.isfinite(pixels).all(-1).any(axis=(0, 2))
        pixels, frames = pixels[:, kept], frames[kept]
    return MultiviewSession(X, pixels, np.isfinite(pixels).all(-1), sizes, names, frames)
