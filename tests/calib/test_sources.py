"""Camera sources (camfit/calib/_sources.py): videos and image folders of a rendered ChArUco board, each frame
warped by a known homography H_k, so that a corner's pixel is H_k applied to where the render puts it (the
board's layout from cv2.aruco.CharucoBoard.getChessboardCorners, the render's pixel from its dpi and margin).
MJPG compression moves a corner by well under 0.5 px. Pairings are checked against names written by hand.
"""

import os

import cv2
import numpy as np
import pytest

from camfit.calib import (camera_source, check_frame_counts, detect_sources, parse_camera_option,
                          parse_camera_options, parse_target, render_target, video_frames, view_names_by_stem)

SPEC = "charuco:5x4:0.01:0.0075:DICT_4X4_50"
DPI, MARGIN = 120.0, 0.004
SIZE = (320, 256)
TARGET = parse_target(SPEC)


def _render_pixels():
    board = cv2.aruco.CharucoBoard((5, 4), 0.01, 0.0075, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    return (np.asarray(board.getChessboardCorners())[:, :2] + MARGIN) * DPI / 0.0254 - 0.5


RENDER_PIXELS = _render_pixels()
BOARD = render_target(TARGET, DPI, MARGIN)


def _warp(k, cam=0):
    """Frame k of camera cam: a small turn, a shift of a few pixels a frame and a little perspective."""
    a = 0.03 * np.sin(k + 2 * cam)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 20 + 3 * k + 5 * cam], [s, c, 15 + 2 * k], [2e-4 * np.cos(k), 1e-4 * k, 1.0]])


def _frame(k, cam=0):
    return cv2.warpPerspective(BOARD, _warp(k, cam), SIZE, flags=cv2.INTER_LINEAR, borderValue=255)


def _expected(ids, k, cam=0):
    return cv2.perspectiveTransform(RENDER_PIXELS[ids][None], _warp(k, cam))[0]


def _write_video(path, n, cam=0):
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, SIZE)
    for k in range(n):
        out.write(cv2.cvtColor(_frame(k, cam), cv2.COLOR_GRAY2BGR))
    out.release()
    return str(path)


def _write_images(folder, names, frames, cam=0):
    os.makedirs(folder, exist_ok=True)
    for name, k in zip(names, frames):
        cv2.imwrite(os.path.join(folder, name), _frame(k, cam))
    return str(folder)


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    d = tmp_path_factory.mktemp("videos")
    return {"cam0": _write_video(d / "cam0.avi", 7, 0), "cam1": _write_video(d / "cam1.avi", 7, 1),
            "short": _write_video(d / "short.avi", 5, 1)}


def _check_views(views, cam=0):
    for view, vc in views.items():
        assert len(vc.ids) > 0
        np.testing.assert_allclose(vc.pixels, _expected(vc.ids, int(view), cam), atol=0.5)


def test_video_corners_are_the_known_warp(videos):
    det = detect_sources({"cam0": videos["cam0"]}, TARGET)
    views = det.corners.cameras["cam0"]
    assert list(views) == [f"{k:06d}" for k in range(7)]
    assert all(vc.ids.tolist() == list(range(12)) for vc in views.values())   # the board lies wholly inside
    _check_views(views)
    assert det.frames == {"cam0": 7} and det.pair == "index" and det.unseen == []
    assert det.corners.image_size == {"cam0": SIZE} and det.corners.target == SPEC


def test_every_takes_every_kth_frame(videos):
    ticks = []
    det = detect_sources({"cam0": videos["cam0"]}, TARGET, every=3, progress=lambda i, n, s: ticks.append((i, n)))
    views = det.corners.cameras["cam0"]
    assert list(views) == ["000000", "000003", "000006"]
    _check_views(views)   # each frame moves the board ≥ 2 px, so another frame's corners would miss by that
    assert ticks == [(1, 3), (2, 3), (3, 3)] and det.frames == {"cam0": 7}
    assert [k for k, _ in video_frames(videos["cam0"], every=3)] == [0, 3, 6]


def test_videos_paired_by_index(videos):
    det = detect_sources({"cam0": videos["cam0"], "cam1": videos["cam1"]}, TARGET, every=2)
    want = ["000000", "000002", "000004", "000006"]
    assert list(det.corners.cameras["cam0"]) == want and list(det.corners.cameras["cam1"]) == want
    _check_views(det.corners.cameras["cam1"], cam=1)


def test_partial_views_in_a_video(tmp_path):
    cut = _write_video(tmp_path / "cut.avi", 3, cam=-25)   # the board's left part lies left of the frame
    views = detect_sources({"cut": cut}, TARGET).corners.cameras["cut"]
    inside = [np.flatnonzero(_expected(np.arange(12), k, -25)[:, 0] > 0) for k in range(3)]
    for k, (view, vc) in enumerate(views.items()):
        assert 0 < len(vc.ids) < 12 and set(vc.ids) <= set(inside[k])
    _check_views(views, cam=-25)


def test_unequal_frame_counts(videos):
    cams = {"cam0": videos["cam0"], "short": videos["short"]}
    with pytest.raises(ValueError, match=r"cam0 7, short 5.*allow_unequal=True"):
        detect_sources(cams, TARGET)
    det = detect_sources(cams, TARGET, allow_unequal=True)
    assert len(det.corners.cameras["cam0"]) == 7 and list(det.corners.cameras["short"]) == [f"{k:06d}" for k in
                                                                                            range(5)]
    with pytest.raises(ValueError, match=r"a 3, b 2"):
        check_frame_counts({"a": 3, "b": 2})


def test_images_paired_by_name_and_by_index(tmp_path):
    left = _write_images(tmp_path / "L", ["left10.png", "left2.png", "left1.png"], [4, 2, 1])
    right = _write_images(tmp_path / "R", ["right1.png", "right2.png", "right10.png"], [1, 2, 4], cam=1)
    det = detect_sources({"left": left, "right": right}, TARGET)
    assert det.pair == "name"
    assert list(det.corners.cameras["left"]) == ["1", "2", "10"] == list(det.corners.cameras["right"])
    frame_of = {"1": 1, "2": 2, "10": 4}   # as written above
    for v, vc in det.corners.cameras["left"].items():
        np.testing.assert_allclose(vc.pixels, _expected(vc.ids, frame_of[v]), atol=0.5)
    det = detect_sources({"left": left, "right": f"{right}/right*.png"}, TARGET, pair="index")
    views = det.corners.cameras["left"]
    assert list(views) == ["000000", "000001", "000002"]   # natural order: left1, left2, left10
    np.testing.assert_allclose(views["000002"].pixels, _expected(views["000002"].ids, 4), atol=0.5)
    with pytest.raises(ValueError, match="left 3, right 2"):
        detect_sources({"left": left, "right": f"{right}/right?.png"}, TARGET, pair="index")


def test_view_names_by_stem():
    assert list(view_names_by_stem(["a/left01.jpg", "a/left02.jpg", "a/left10.jpg"]).values()) == ["01", "02", "10"]
    assert list(view_names_by_stem(["cam0/000123.png", "cam0/000124.png"]).values()) == ["000123", "000124"]
    assert list(view_names_by_stem(["x/img_7_left.png", "x/img_12_left.png"]).values()) == ["7", "12"]
    assert list(view_names_by_stem(["x/11_l.png", "x/21_l.png"]).values()) == ["11", "21"]
    assert list(view_names_by_stem(["x/frame.png"]).values()) == ["frame"]   # nothing left: the stem


def test_camera_that_never_sees_the_board(tmp_path, videos):
    blank = tmp_path / "blank"
    blank.mkdir()
    for k in range(3):
        cv2.imwrite(str(blank / f"{k:06d}.png"), np.full(SIZE[::-1], 200, np.uint8))
    det = detect_sources({"cam0": videos["cam0"], "blank": str(blank)}, TARGET, pair="index", allow_unequal=True)
    assert det.unseen == ["blank"] and det.corners.cameras["blank"] == {}
    assert det.corners.image_size["blank"] == SIZE and len(det.problems["blank"]) == 3


@pytest.mark.parametrize("text, match", [
    ("cam0", "must have the form --camera NAME=SOURCE"),
    ("=videos/a.mp4", "must have the form --camera NAME=SOURCE"),
    ("cam0=", "must have the form --camera NAME=SOURCE"),
    ("cam 0=a.mp4", "the name 'cam 0' may hold only"),
])
def test_parse_camera_option_errors(text, match):
    with pytest.raises(ValueError, match=f"option `--camera {text}`.*{match}"):
        parse_camera_option(text)


def test_parse_camera_options():
    assert parse_camera_options(["a=x.mp4", "b=data/*.png"]) == {"a": "x.mp4", "b": "data/*.png"}
    assert parse_camera_option("left=data/left*.jpg") == ("left", "data/left*.jpg")
    with pytest.raises(ValueError, match="option `--camera`: camera 'a' is given twice"):
        parse_camera_options(["a=x.mp4", "b=y.mp4", "a=z.mp4"])


def test_source_errors(tmp_path, videos):
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"not a video " * 50)
    (tmp_path / "empty").mkdir()
    (tmp_path / "text").mkdir()
    (tmp_path / "text" / "notes.txt").write_text("x")
    cases = [
        ({"cam0": str(bad)}, {}, f"camera 'cam0': the video '{bad}' does not open"),
        ({"cam0": str(tmp_path / "none.mp4")}, {}, "camera 'cam0': '.*none.mp4' does not exist"),
        ({"cam3": str(tmp_path / "empty")}, {}, "camera 'cam3': the folder .* holds no image"),
        ({"cam3": str(tmp_path / "text")}, {}, "camera 'cam3': the folder .* holds no image"),
        ({"cam4": str(tmp_path / "*.png")}, {}, "camera 'cam4': the image glob .* matches no file"),
        ({"cam0": videos["cam0"]}, {"pair": "name"}, "camera 'cam0' is a video"),
        ({"cam0": videos["cam0"]}, {"pair": "time"}, "argument `pair` must be one of auto, index, name"),
        ({"cam0": videos["cam0"]}, {"every": 0}, "argument `every` must be a whole number"),
        ({}, {}, "argument `cameras` must name at least one camera"),
    ]
    for cams, kw, match in cases:
        with pytest.raises(ValueError, match=match):
            detect_sources(cams, TARGET, **kw)
    assert camera_source("c", videos["cam0"]).kind == "video"
