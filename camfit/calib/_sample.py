"""The sample data shipped with camfit: OpenCV's own stereo chessboard set."""

from __future__ import annotations

from pathlib import Path


def sample_stereo_9x6() -> Path:
    """The folder of OpenCV's stereo sample (13 pairs left01…right14.jpg, 9 × 6 corners, 25 mm squares).

    It holds the JPEGs, ``corners_9x6_subpix.npz`` (OpenCV 5.1's sub-pixel corners), OpenCV's shipped
    calibration files, ``MEASURED_opencv_5.1.0.json`` and the licence (``debian_copyright.txt``).
    """
    d = Path(__file__).resolve().parents[1] / "data" / "opencv_stereo_9x6"
    if not d.is_dir():
        raise FileNotFoundError(f"camfit's sample data folder {d} is missing: reinstall camfit.")
    return d
