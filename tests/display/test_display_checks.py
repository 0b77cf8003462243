"""Issue 36's display checks, before any fit: duplicate sessions named, alignment pixels outside `image_size`
named by session, eye and index, and near-planar alignments told apart from a wrong `pixel_convention`."""

import copy

import numpy as np
import pytest

from camfit.display import calibrate_display
from camfit.display._alignments import DUPLICATE_M, DUPLICATE_PX, check_duplicates, read_sessions
from camfit.numerics import NEAR_PLANAR, planarity
from data_synth import alignment_sessions


def test_one_wearing_copied_is_named_as_duplicate_sessions():
    ds = alignment_sessions(3, n_sessions=2, n_alignments=8)
    s = ds.sessions
    copied = [s[0], s[1], copy.deepcopy(s[0]), copy.deepcopy(s[0])]
    with pytest.raises(ValueError, match=r"argument `sessions` holds duplicate sessions \(sessions\[2\] repeats "
                                         r"sessions\[0\], sessions\[3\] repeats sessions\[0\]"):
        calibrate_display(copied, ds.image_size, model="screen")
    # A copy with the pixels jittered by the wearer's own noise is still one wearing …
    jittered = copy.deepcopy(s[0])
    for v in jittered.values():
        v["pixels"] = np.asarray(v["pixels"]) + 0.3 * DUPLICATE_PX
    with pytest.raises(ValueError, match=r"sessions\[1\] repeats sessions\[0\]"):
        calibrate_display([s[0], jittered], ds.image_size, model="dlt")
    # … but the same crosshair pixels aligned from another head position (points moved by 1 cm) are not.
    moved = copy.deepcopy(s[0])
    for v in moved.values():
        v["points"] = np.asarray(v["points"]) + 10 * DUPLICATE_M
    units = read_sessions([s[0], moved, s[1]], ds.image_size[1], "opencv")
    check_duplicates(units, 3)


def test_alignment_pixels_outside_the_display_are_named():
    ds = alignment_sessions(3, n_sessions=2, n_alignments=8)
    W, H = ds.image_size
    bad = copy.deepcopy(ds.sessions)
    px = np.asarray(bad[1]["right"]["pixels"]) * 2.0       # as if from a display twice as large
    bad[1]["right"]["pixels"] = px
    k = int(np.argmax((px[:, 0] > W - 0.5) | (px[:, 1] > H - 0.5)))
    with pytest.raises(ValueError, match=rf"argument `sessions\[1\]\['right'\]\['pixels'\]\[{k}\]` lies outside the "
                                         rf"{W}×{H} display of `image_size`"):
        calibrate_display(bad, ds.image_size, model="dlt")
    # The edges of the outer pixels are inside: −0.5 and W − 0.5.
    edge = copy.deepcopy(ds.sessions)
    edge[0]["left"]["pixels"] = np.asarray(edge[0]["left"]["pixels"]).copy()
    edge[0]["left"]["pixels"][0] = [-0.5, H - 0.5]
    units = read_sessions(edge, H, "opencv")
    from camfit.display._alignments import check_inside

    check_inside(units, (W, H))


def test_near_planar_alignments_are_not_blamed_on_the_pixel_convention():
    """Each point moved along its own ray (same pixel) onto a plane, within 1 mm: the DLT's depth is noise,
    and it used to be reported as "the data fit a mirror image: is `pixel_convention` right?"."""
    ds = alignment_sessions(67, n_sessions=1, n_alignments=12)
    s, e = ds.sessions[0]["left"], ds.eye_positions[0]["left"]
    X = np.asarray(s["points"])
    d = X - e
    z = X[:, 2].mean() + np.random.default_rng(67).normal(size=len(X)) * 1e-3
    Xp = e + ((z - e[2]) / d[:, 2])[:, None] * d
    assert 1e-6 < planarity(Xp)[1] < NEAR_PLANAR
    with pytest.raises(ValueError, match=r"argument `sessions\[0\]\['left'\]`: the points lie nearly on one plane; "
                                         "depth is barely determined") as err:
        calibrate_display([{"left": {"points": Xp, "pixels": s["pixels"]}}], ds.image_size, model="dlt")
    assert "pixel_convention" not in str(err.value)
