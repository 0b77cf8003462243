"""Calibration targets with ids (camfit/calib/_targets.py) and the stored corners with ids (_id_corners.py).

Each printed target is detected in its own render, blurred by a Gaussian of σ = 1 px (a camera's blur; a
symmetric blur moves no corner), and every corner must lie within 0.1 px of where the board's layout puts it at
that dpi: print point (x, y) m → OpenCV pixel ((margin + x)·dpi/0.0254 − 0.5, …). The layouts below are written
from their sources (OpenCV's chessboard order, cv2.aruco.CharucoBoard, Kalibr's GridCalibrationTargetAprilgrid,
OpenCV's calibration sample for circle grids), not from camfit.
"""

import json

import cv2
import numpy as np
import pytest

from camfit.calib import (IdCorners, ViewCorners, board_object_points, dense_id_corners, detect_targets,
                          id_corners_from_detections, parse_target, read_id_corners, render_target, write_id_corners)
from camfit.cli.main import main

MARGIN = 0.008


def _pixels(print_xy, dpi, margin=MARGIN):
    return (np.asarray(print_xy) + margin) * dpi / 0.0254 - 0.5


def _chessboard_layout(cols, rows, sq):   # inner corner (row i, col j) one square in from the pattern's corner
    i, j = np.divmod(np.arange(cols * rows), cols)
    return np.column_stack([(j + 1) * sq, (i + 1) * sq])


def _charuco_layout(sx, sy, sq, mk, dic):
    board = cv2.aruco.CharucoBoard((sx, sy), sq, mk, cv2.aruco.getPredefinedDictionary(dic))
    return np.asarray(board.getChessboardCorners())[:, :2]


def _kalibr_points(cols, rows, tag, r):
    """GridCalibrationTargetAprilgrid::createGridPoints: point r·(2·cols) + c of the 2·rows × 2·cols grid, y up."""
    pts = []
    for rr in range(2 * rows):
        for c in range(2 * cols):
            pts.append(((c // 2) * (1 + r) * tag + (c % 2) * tag, (rr // 2) * (1 + r) * tag + (rr % 2) * tag))
    return np.array(pts)


def _aprilgrid_layout(cols, rows, tag, r):   # Kalibr's frame on the page: its corner squares start r·tag out
    p = _kalibr_points(cols, rows, tag, r)
    return np.column_stack([p[:, 0] + r * tag, rows * (1 + r) * tag - p[:, 1]])


def _circles_layout(cols, rows, s, asym):   # OpenCV's calib sample, calcBoardCornerPositions; a spacing of paper
    i, j = np.divmod(np.arange(cols * rows), cols)
    x = (2 * j + i % 2) if asym else j
    return np.column_stack([x * s, i * s]) + s


CASES = [
    ("chessboard:9x6:0.01", 200, _chessboard_layout(9, 6, 0.01)),
    ("charuco:5x7:0.012:0.009:DICT_5X5_100", 200, _charuco_layout(5, 7, 0.012, 0.009, cv2.aruco.DICT_5X5_100)),
    ("charuco:4x4:0.012:0.009:4x4_50:inverted", 200, _charuco_layout(4, 4, 0.012, 0.009, cv2.aruco.DICT_4X4_50)),
    ("aprilgrid:4x3:0.012:0.3", 200, _aprilgrid_layout(4, 3, 0.012, 0.3)),
    ("circles:6x5:0.008", 150, _circles_layout(6, 5, 0.008, False)),
    ("circles:4x7:0.006:asymmetric", 150, _circles_layout(4, 7, 0.006, True)),
]


@pytest.mark.parametrize("spec, dpi, layout", CASES, ids=[c[0].split(":")[0] + str(k) for k, c in enumerate(CASES)])
def test_camfit_board_prints_a_target_camfit_detects_at_its_layout(tmp_path, capsys, spec, dpi, layout):
    png = tmp_path / "board.png"
    assert main(["board", spec, "-o", str(png), "--dpi", str(dpi), "--margin", str(MARGIN)]) == 0
    assert "wrote" in capsys.readouterr().out
    seen = tmp_path / "seen.png"
    cv2.imwrite(str(seen), cv2.GaussianBlur(cv2.imread(str(png), cv2.IMREAD_GRAYSCALE), (0, 0), 1.0))
    target = parse_target(spec)
    det = detect_targets([str(seen)], target)
    assert det.problems == {}
    view = det.views[str(seen)]
    assert view["ids"] == list(range(len(layout)))
    err = np.abs(np.array(view["pixels"]) - _pixels(layout, dpi))
    assert err.max() < 0.1, err.max()


def test_half_a_charuco_board_gives_its_visible_ids_at_their_places():
    target = parse_target("charuco:6x8:0.012:0.009:DICT_5X5_100")
    dpi = 200
    img = cv2.GaussianBlur(render_target(target, dpi, MARGIN), (0, 0), 1.0)
    expected = _pixels(_charuco_layout(6, 8, 0.012, 0.009, cv2.aruco.DICT_5X5_100), dpi)
    cut = int(round((MARGIN + 3 * 0.012) * dpi / 0.0254))          # the right half of the board hidden
    img[:, cut:] = 255
    ids, pix = target.detect(img)
    np.testing.assert_array_equal(ids, np.flatnonzero(expected[:, 0] < cut - 5))   # the 2 × 7 left of the cut
    assert np.abs(pix - expected[ids]).max() < 0.1


def test_an_aprilgrid_tag_is_kalibrs_print_of_its_36h11_code():
    # Kalibr's kalibr_create_target_pdf draws a tag black where bit 6i + j of its code is unset, turns the matrix
    # by np.rot90(·, 2) and puts row i at the top, inside a 2-bit black border; t36h11[0], t36h11[1] from there.
    codes = {0: 0xd5d628584, 1: 0xd97f18b49}
    target = parse_target("aprilgrid:2x1:0.0254:0.5")
    img = render_target(target, 100, 0.0)                           # a tag 100 px, a bit 10 px
    for tag, code in codes.items():
        black = np.array([[not code & (1 << (6 * i + j)) for j in range(6)] for i in range(6)])
        x0, y0 = 50 + 150 * tag, 50                                 # a gap of half a tag, tags 150 px apart
        cells = img[y0 + 25:y0 + 85:10, x0 + 25:x0 + 85:10] < 128   # the 6 × 6 data bits' centres
        np.testing.assert_array_equal(cells, np.rot90(black, 2))


def test_object_points_are_the_sources_values():
    np.testing.assert_array_equal(parse_target("chessboard:9x6:0.025").object_points,
                                  board_object_points(9, 6, 0.025))
    board = cv2.aruco.CharucoBoard((5, 7), 0.04, 0.03, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100))
    ch = parse_target("charuco:5x7:0.04:0.03:DICT_5X5_100")
    np.testing.assert_allclose(ch.object_points, board.getChessboardCorners(), atol=1e-7)   # float32 there
    i, j = np.divmod(np.arange(24), 4)
    np.testing.assert_allclose(ch.object_points[:, :2], np.column_stack([(j + 1) * 0.04, (i + 1) * 0.04]),
                               atol=1e-7)
    # Kalibr's diagram of a 2 × 2 grid: 0-1 tag 0, 2-3 tag 1 on the bottom row, 8 tag 2's, 12-15 the top row.
    ag = parse_target("aprilgrid:2x2:0.1:0.25").object_points
    np.testing.assert_allclose(ag[[0, 1, 2, 3, 4, 8, 12, 15], :2], [[0, 0], [0.1, 0], [0.125, 0], [0.225, 0],
                                                                  [0, 0.1], [0, 0.125], [0, 0.225], [0.225, 0.225]])
    np.testing.assert_allclose(ag[:, :2], _kalibr_points(2, 2, 0.1, 0.25))
    np.testing.assert_allclose(parse_target("circles:4x11:0.02:asymmetric").object_points[:, :2],
                               _circles_layout(4, 11, 0.02, True) - 0.02)


@pytest.mark.parametrize("spec, why", [
    ("chessbord:9x6:0.025", "is not a board kind"),
    ("chessboard:9*6:0.025", "is not COLSxROWS"),
    ("chessboard:9x6", "takes 2 fields"),
    ("chessboard:9x1:0.025", "at least 2x2"),
    ("charuco:5x7:0.04:0.05:DICT_5X5_100", "must be smaller than the square"),
    ("charuco:5x7:0.04:0.03:DICT_5X5_7", "is not a cv2.aruco dictionary"),
    ("charuco:20x20:0.04:0.03:DICT_4X4_50", "needs 200 markers"),
    ("aprilgrid:6x6:0.088:-0.3", "is not a positive number"),
    ("circles:4x11:0.02:skewed", "must be `asymmetric`"),
])
def test_a_spec_that_does_not_parse_names_itself_and_its_form(spec, why):
    with pytest.raises(ValueError, match="does not parse|is not a cv2.aruco") as err:
        parse_target(spec)
    assert repr(spec) in str(err.value) and why in str(err.value)
    if "not a board kind" not in why and "dictionary" not in why:
        assert "the form is " + spec.split(":")[0] in str(err.value)


def test_camfit_board_bad_spec_is_exit_2_and_the_pdf_is_at_true_size(tmp_path, capsys):
    assert main(["board", "charuco:5x7:0.04", "-o", str(tmp_path / "b.png")]) == 2
    assert "does not parse" in capsys.readouterr().err
    pdf = tmp_path / "b.pdf"
    assert main(["board", "chessboard:9x6:0.025", "-o", str(pdf), "--margin", "0.01"]) == 0
    box = [float(v) for v in pdf.read_bytes().split(b"/MediaBox [")[1].split(b"]")[0].split()]
    np.testing.assert_allclose(box[2:], [(10 * 25 + 20) / 25.4 * 72, (7 * 25 + 20) / 25.4 * 72])   # pt


def _two_camera_corners():
    target = parse_target("aprilgrid:2x2:0.05:0.3")
    obj = {int(i): p for i, p in zip(target.ids, target.object_points)}
    cams = {"cam0": {"1": ViewCorners(np.array([0, 1, 5]), np.array([[10.0, 20.0], [30.5, 20.25], [11.0, 50.0]])),
                     "2": ViewCorners(np.array([3]), np.array([[1.0, 2.0]]))},
            "cam1": {"2": ViewCorners(np.array([5, 1]), np.array([[7.0, 8.0], [9.0, 1.0 / 3.0]]))},
            "cam2": {}}
    return IdCorners({"cam0": (640, 480), "cam1": (800, 600), "cam2": (640, 480)}, obj, cams, target.spec)


def test_id_corners_round_trip_and_dense_arrays(tmp_path):
    c = _two_camera_corners()
    path = tmp_path / "corners.json"
    write_id_corners(str(path), c)
    back = read_id_corners(str(path))
    assert back.image_size == c.image_size and back.target == c.target
    assert all(np.array_equal(back.object_points[i], c.object_points[i]) for i in c.object_points)
    for cam, views in c.cameras.items():
        for v, vc in views.items():
            assert np.array_equal(back.cameras[cam][v].ids, vc.ids)
            assert np.array_equal(back.cameras[cam][v].pixels, vc.pixels)      # exact: 1/3 too
    d = dense_id_corners(back)
    assert d.cameras == ["cam0", "cam1", "cam2"] and d.views == ["1", "2"]
    np.testing.assert_array_equal(d.ids, [0, 1, 3, 5])
    np.testing.assert_array_equal(d.object_points, [c.object_points[i] for i in (0, 1, 3, 5)])
    mask = np.zeros((3, 2, 4), bool)
    mask[0, 0, [0, 1, 3]] = mask[0, 1, 2] = mask[1, 1, [1, 3]] = True
    np.testing.assert_array_equal(d.mask, mask)
    np.testing.assert_array_equal(d.pixels[1, 1, 1], [9.0, 1.0 / 3.0])
    np.testing.assert_array_equal(d.pixels[0, 0, 3], [11.0, 50.0])
    assert np.all(d.pixels[~d.mask] == 0)
    np.testing.assert_array_equal(d.image_size, [[640, 480], [800, 600], [640, 480]])


def test_detections_of_two_cameras_become_id_corners(tmp_path):
    target = parse_target("charuco:5x7:0.012:0.009:DICT_5X5_100")
    img = cv2.GaussianBlur(render_target(target, 200, MARGIN), (0, 0), 1.0)
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    cv2.imwrite(str(tmp_path / "a" / "v1.png"), img)
    cv2.imwrite(str(tmp_path / "b" / "v1.png"), img[:, ::-1].copy())   # a mirror: no board
    calls = []
    dets = {cam: detect_targets([str(tmp_path / cam / "v1.png")], target, progress=lambda *a: calls.append(a))
            for cam in ("a", "b")}
    assert len(calls) == 2 and "not found" in dets["b"].problems[str(tmp_path / "b" / "v1.png")]
    c = id_corners_from_detections(target, dets)
    assert list(c.cameras["a"]["v1"].ids) == list(range(24)) and c.cameras["b"] == {}
    assert c.image_size["b"] == (img.shape[1], img.shape[0])


def _doc():
    return {"image_size": {"cam0": [640, 480]}, "object_points": {"0": [0, 0, 0], "1": [0.1, 0, 0]},
            "cameras": {"cam0": {"v1": {"ids": [0, 1], "pixels": [[1, 2], [3, 4]]}}}}


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(cameraz={}), r"field `cameraz` is not a known field \(did you mean `cameras`\?\)"),
    (lambda d: d["cameras"]["cam0"]["v1"].update(pixel=[]), r"field `cameras\.cam0\.v1\.pixel` is not a known"),
    (lambda d: d["cameras"]["cam0"]["v1"].update(ids=[1, 1]), r"camera 'cam0', view 'v1': id 1 appears 2 times"),
    (lambda d: d["cameras"]["cam0"]["v1"].update(ids=[0, 7]), r"camera 'cam0', view 'v1': id 7 is not on the board"),
    (lambda d: d["cameras"]["cam0"]["v1"].update(ids=[0]), r"camera 'cam0', view 'v1': 1 ids but pixels of shape"),
    (lambda d: d["image_size"].pop("cam0"), r"camera 'cam0' has no image size"),
    (lambda d: d["object_points"].update(x=[0, 0, 0]), r"`object_points\.x`: the key must be a whole-number id"),
])
def test_a_bad_corners_file_names_the_field_camera_view_or_id(tmp_path, edit, message):
    doc = _doc()
    edit(doc)
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=rf"^corners file .*{message}"):
        read_id_corners(str(path))


def test_an_unknown_field_is_a_warning_when_lenient(tmp_path):
    doc = _doc()
    doc["note"] = "seen"
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    with pytest.warns(UserWarning, match="corners field `note` is not a known field and is ignored"):
        c = read_id_corners(str(path), strict=False)
    np.testing.assert_array_equal(c.cameras["cam0"]["v1"].pixels, [[1, 2], [3, 4]])


def test_the_same_aprilgrid_tag_twice_in_an_image_is_an_error_naming_it(tmp_path):
    one = render_target(parse_target("aprilgrid:1x1:0.02:0.3"), 150, MARGIN)
    path = tmp_path / "twice.png"
    cv2.imwrite(str(path), cv2.GaussianBlur(np.hstack([one, one]), (0, 0), 1.0))
    with pytest.raises(ValueError, match=r"image '.*twice\.png': AprilTag 0 is seen twice"):
        detect_targets([str(path)], parse_target("aprilgrid:2x1:0.02:0.3"))
