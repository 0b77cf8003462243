"""A seeded sweep of hostile variations of real corners (OpenCV's 13-pair sample): random subsets of views,
corners dropped at random, views shrunk about the image centre, duplicated views, one view scaled. Each
calibration is either refused, flagged (``degenerate``), or within 5 of its own σ of the reference: the
13-pair calibration, moved as the variation moves it (a shrink by s about the centre c maps fx → s·fx and
cx → c + s·(cx − c), and leaves the distortion and T alone).

The subsets have 8 views: of this sample's subsets of 3, 4 and 5 pairs 14, 8.7 and 2.5 % lie beyond 5σ of the
13-pair fit, unflagged, as none is a degenerate set (their σ over f ≤ 0.03, board normals ≥ 7° apart); of 6–10
pairs none (``python experiments/exp12_degenerate_views.py``, 80 subsets per size)."""

import numpy as np
import pytest

from camfit.calib import calibrate_stereo, sample_stereo_9x6
from camfit.calib._calibrate import load_stored_corners
from camfit.calib._views import natural_sorted, stack_views

V, PER_KIND = 8, 6
# fx fy cx cy (left, right; px) and T (m) of the 13-pair joint calibration, from
#   calibrate_stereo(obj, left, right, size) on corners_9x6_subpix.npz (natural view order), printed '%.9g'
# (experiments/results/calibration_sample/calibration.json holds the same from the JPEGs to 1e-4 px).
REFERENCE = np.array([535.746629, 535.588705, 342.353297, 235.029188, 539.595312, 539.092779, 328.214619, 248.819375,
                      -0.0834476376, 0.000963953515, -7.53066169e-06])


@pytest.fixture(scope="module")
def sample():
    obj, size, views = load_stored_corners(str(sample_stereo_9x6() / "corners_9x6_subpix.npz"))
    names = natural_sorted(views["left"])
    X, L = stack_views(obj, views["left"], names)
    return X, L, stack_views(obj, views["right"], names)[1], size


def _params(res):
    """(…, 11) fx fy cx cy of both cameras and T, and their σ."""
    K = [np.asarray(k) for k in (res.K_left, res.K_right)]
    p = [k[..., i, j] for k in K for i, j in ((0, 0), (1, 1), (0, 2), (1, 2))]
    sd = [np.asarray(s)[..., i] for s in (res.stddev_left, res.stddev_right) for i in range(4)]
    return (np.concatenate([np.stack(p, -1), np.asarray(res.T)], -1),
            np.concatenate([np.stack(sd, -1), np.asarray(res.stddev_T)], -1))


def _shrunk(p, s, centre):
    """The reference's parameters ``p`` (11,) for corners shrunk by ``s`` about ``centre`` (cx, cy)."""
    q = p.copy()
    for e in (0, 4):
        q[e:e + 2] *= s
        q[e + 2:e + 4] = centre + s * (p[e + 2:e + 4] - centre)
    return q


def test_hostile_variations_are_refused_flagged_or_within_5_sigma(sample):
    X, L, R, size = sample
    X = X[0]                                                   # one board for every view
    ref = REFERENCE
    rng = np.random.default_rng(36)
    centre = (np.asarray(size, float) - 1) / 2
    subsets = np.array([np.sort(rng.choice(13, V, replace=False)) for _ in range(3 * PER_KIND)])
    Ls, Rs, want = L[subsets].copy(), R[subsets].copy(), np.tile(ref, (len(subsets), 1))
    drop = slice(PER_KIND, 2 * PER_KIND)                       # a quarter of the corners unseen, per view
    gone = rng.random(Ls[drop].shape[:-1]) < 0.25
    Ls[drop] = np.where(gone[..., None], np.nan, Ls[drop])
    for b in range(2 * PER_KIND, 3 * PER_KIND):                # shrunk by 0.7–0.95 about the image centre
        s = rng.uniform(0.7, 0.95)
        Ls[b], Rs[b], want[b] = centre + s * (Ls[b] - centre), centre + s * (Rs[b] - centre), _shrunk(ref, s, centre)
    res = calibrate_stereo(X, Ls, Rs, size)                    # one batched call: one program
    got, sd = _params(res)
    z = np.max(np.abs(got - want) / sd, -1)
    flagged = np.asarray(res.degenerate) != ""
    assert np.all(np.asarray(res.converged))
    assert np.all((z < 5) | flagged), (z, res.degenerate)
    # The real views are not a degenerate set: nothing is flagged, and the σ is not a blanket (z spreads).
    assert not np.any(flagged) and np.median(z) > 0.5, z


def test_duplicated_and_scaled_views_are_refused(sample):
    X, L, R, size = sample
    X = X[0]                                                   # one board for every view
    rng = np.random.default_rng(37)
    for _ in range(4):
        s = np.sort(rng.choice(13, V, replace=False))
        a, b = rng.choice(V, 2, replace=False)
        dup_L, dup_R = L[s].copy(), R[s].copy()
        dup_L[b], dup_R[b] = dup_L[a] + rng.normal(0, 0.05, dup_L[a].shape), dup_R[a]   # a copy, within noise
        with pytest.raises(ValueError, match=f"view {max(a, b)} repeats {min(a, b)}"):
            calibrate_stereo(X, dup_L, dup_R, size)
        big_L = L[s].copy()
        big_L[a] = big_L[a].mean(0) + rng.uniform(1.8, 2.5) * (big_L[a] - big_L[a].mean(0))   # another image's size
        with pytest.raises(ValueError, match=f"argument `pixels_left`: (the board of )?view {a} "):
            calibrate_stereo(X, big_L, R[s], size)


def _fronto_parallel(rng, n_views=13):
    """OpenCV's 9×6 board seen square-on (turned about the optical axis only) by K = 600 px, 0.3 px noise."""
    cv2 = pytest.importorskip("cv2")
    from camfit.calib import board_object_points

    X = np.asarray(board_object_points(9, 6, 0.025), np.float64)
    K = np.array([[600.0, 0, 322], [0, 600.0, 236], [0, 0, 1]])
    views = []
    for _ in range(n_views):
        rv = np.array([0.0, 0.0, rng.uniform(-0.3, 0.3)])
        tv = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), rng.uniform(0.3, 0.45)]) \
            - cv2.Rodrigues(rv)[0] @ [0.1, 0.0625, 0]
        views.append(cv2.projectPoints(X, rv, tv, K, np.zeros(5))[0][:, 0] + rng.normal(0, 0.3, (len(X), 2)))
    return X, np.array(views), K


def test_parallel_boards_are_flagged_and_the_cli_exits_1(tmp_path, capsys):
    """Boards all parallel leave the focal length undetermined (Zhang 2000, §3.3): on them OpenCV
    (cv2.calibrateCameraExtended) answers fx ≈ 7000 px ± 1.3 for the true 600, a σ that cannot be trusted;
    camfit's result says so in ``degenerate``, and `camfit calibrate` prints one line naming why, writes it
    as ``sigma_untrusted`` and exits 1."""
    import json

    import cv2

    from camfit.cli.main import main

    X, views, K = _fronto_parallel(np.random.default_rng(3))
    _, K_cv, _, _, _, sd_cv, _, _ = cv2.calibrateCameraExtended(
        [X.astype(np.float32)] * len(views), list(views.astype(np.float32)), (640, 480), None, None)
    assert abs(K_cv[0, 0] - K[0, 0]) > 100 * sd_cv[0, 0]
    path = tmp_path / "fronto.json"
    path.write_text(json.dumps({"image_size": [640, 480], "object_points": X.tolist(),
                                "camera": {f"{i + 1:02d}": v.tolist() for i, v in enumerate(views)}}))
    code = main(["calibrate", "--corners", str(path), "--no-figures", "-o", str(tmp_path / "out")])
    out = capsys.readouterr().out
    lines = [s for s in out.splitlines() if "cannot be trusted" in s]
    assert code == 1 and len(lines) == 1 and ("parallel" in lines[0] or "% of the focal length" in lines[0]), out
    rec = json.loads((tmp_path / "out" / "calibration.json").read_text())
    assert rec["sigma_untrusted"] in lines[0]
