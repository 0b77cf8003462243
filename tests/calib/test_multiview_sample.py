"""OpenCV's real multi-camera sessions shipped in camfit/data/opencv_multiview (opencv_extra's multiview test
data): the loader against cv2.FileStorage, and 3cams-one-line calibrated by calibrate_rig to the poses OpenCV's
test checks (modules/calib/test/test_multiview_calib.cpp, MultiViewTest.OneLine: within 1° and 1 cm, RMS ≤ 0.3 px).
experiments/exp13_real_multiview.py runs the rest (3cams-hetero with its fisheye camera, OpenCV's fits)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from camfit.calib import (MULTIVIEW_SESSIONS, calibrate_rig, load_opencv_points, multiview_session, parse_target,
                          sample_multiview)

FRAMES = {"3cams-hetero": {"cam_7": 48, "cam_4": 79, "cam_8": 40},
          "3cams-one-line": {"cam_0": 45, "cam_1": 48, "cam_3": 44}}
"""Frames per camera file, as cv2.FileStorage counts the frame_N nodes (the readers here must agree)."""
DISTINCT = {"cam_0": 29, "cam_1": 32, "cam_3": 29}
"""3cams-one-line's frames per camera once the repeats (the board held still, within 1 px RMS) are left out."""


@pytest.fixture(scope="module")
def one_line():
    """3cams-one-line without its repeats, frames 0–95 (OpenCV's test's), calibrated by calibrate_rig with
    rational8 for every camera (OpenCV's CALIB_RATIONAL_MODEL); and OpenCV's ground truth."""
    gt = json.loads((sample_multiview("3cams-one-line").parent / "opencv_ground_truth.json").read_text())
    m = multiview_session("3cams-one-line", drop_repeats=True)
    keep = m.frame_ids < gt["3cams-one-line"]["num_frames"]
    res = calibrate_rig(m.object_points, m.pixels[:, keep], m.mask[:, keep], m.image_sizes, distortion="rational8",
                        camera_names=m.camera_names)
    return m, res, gt


def _filestorage_frames(path) -> dict:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        return {i: fs.getNode(f"frame_{i}").mat() for i in range(200) if not fs.getNode(f"frame_{i}").empty()}
    finally:
        fs.release()


@pytest.mark.parametrize("session", sorted(FRAMES))
def test_the_loader_reads_what_filestorage_reads(session):
    d = sample_multiview(session)
    for name, count in FRAMES[session].items():
        mine, theirs = load_opencv_points(d / f"{name}.json"), _filestorage_frames(d / f"{name}.json")
        assert len(mine) == len(theirs) == count, name
        assert list(mine) == sorted(theirs)
        for k, pts in mine.items():
            assert pts.shape == (88, 2) and pts.dtype == np.float64
            np.testing.assert_array_equal(pts, theirs[k].reshape(-1, 2).astype(np.float64))
    m = multiview_session(session)
    assert m.camera_names == tuple(FRAMES[session]) == MULTIVIEW_SESSIONS[session][0]
    assert m.pixels.shape == (3, len(m.frame_ids), 88, 2) and m.mask.shape == m.pixels.shape[:3]
    assert tuple(m.mask.all(-1).sum(1)) == tuple(FRAMES[session].values())
    assert not np.any(m.mask.any(-1) & ~m.mask.all(-1))                 # a frame is seen whole or not at all
    assert np.all(np.isnan(m.pixels[~m.mask])) and m.mask.any(axis=(0, 2)).all()


def test_the_board_is_opencvs_and_camfits_target():
    """OpenCV's genAsymmetricObjectPoints(Size(8, 11), 0.04) is camfit's circles:8x11:0.04:asymmetric."""
    X = multiview_session("3cams-one-line").object_points
    expected = [((2 * j + i % 2) * 0.04, i * 0.04, 0.0) for i in range(11) for j in range(8)]
    np.testing.assert_array_equal(X, np.array(expected))
    np.testing.assert_array_equal(X, parse_target("circles:8x11:0.04:asymmetric").object_points)


def test_a_bad_session_names_the_sessions():
    with pytest.raises(ValueError, match="'3cams-hetero', '3cams-one-line'; got '3cams'"):
        sample_multiview("3cams")


def test_the_board_held_still_is_refused_until_the_repeats_are_dropped():
    """3cams-one-line repeats board poses (the board held still): calibrate_rig refuses them, naming the views
    (before compiling anything); drop_repeats=True leaves them out per camera."""
    m = multiview_session("3cams-one-line")
    with pytest.raises(ValueError, match=r"`pixels\[0\] \(cam_0\)`: view 15 repeats 4 .* drop the repeats"):
        calibrate_rig(m.object_points, m.pixels, m.mask, m.image_sizes, camera_names=m.camera_names)
    d = multiview_session("3cams-one-line", drop_repeats=True)
    assert dict(zip(d.camera_names, d.mask.all(-1).sum(1).tolist())) == DISTINCT


def test_one_line_calibrates_to_opencvs_ground_truth(one_line):
    """calibrate_rig (every intrinsic free) ends within OpenCV's tolerances of its test's poses."""
    m, res, gt = one_line
    truth = gt["3cams-one-line"]
    assert res.converged and not res.left_out and not res.views_left_out
    assert res.rms_px <= truth["rms_max"]
    for pose in truth["poses"]:
        cam = res.cameras[pose["camera"]]
        R_gt, T_gt = np.array(pose["R"]), np.array(pose["T"])
        angle = np.rad2deg(np.arccos(np.clip((np.trace(R_gt.T @ cam.R) - 1) / 2, -1.0, 1.0)))
        dist = np.linalg.norm(R_gt.T @ T_gt - cam.R.T @ cam.T)
        assert angle <= gt["angle_tol_deg"] and dist <= gt["pos_tol_m"], (pose["camera"], angle, dist)
