"""The host-side view checks of issue 36 (camfit/calib/_view_checks.py) on OpenCV's 13-pair sample corners:
the real set passes every check; copies, doubled corners and scaled pixels (the issue's reproducers) are named."""

import numpy as np
import pytest

from camfit.calib._view_checks import (check_view_count, corners_outside, distinct_view_count, duplicate_views,
                                       scale_outliers, views_far_outside)


@pytest.fixture(scope="module")
def sample(stereo_9x6_dir):
    d = np.load(stereo_9x6_dir / "corners_9x6_subpix.npz")
    names = sorted(k for k in d.files if k.startswith("left"))
    return np.stack([d[k] for k in names]), names, d["object_points_m"], tuple(int(s) for s in d["image_size"])


def test_the_real_sample_passes_every_check(sample):
    px, names, X, size = sample
    assert duplicate_views(px, names) == []
    assert distinct_view_count(px, names) == 13
    assert corners_outside(px, size, names) == []
    assert views_far_outside(px, size, names) == []
    assert scale_outliers(px, X, names) == []
    check_view_count(13, ("fx", "fy", "cx", "cy", "k1"))


def test_copies_of_one_view_are_duplicates_and_too_few(sample):
    """Issue 36: 13 copies of view 0 gave a converged stereo fit with fx 943 ± 40 (truth 535.7 ± 0.7)."""
    px, names, _, _ = sample
    copies = np.repeat(px[:1], 13, axis=0)
    dups = duplicate_views(copies, names)
    assert [(a, b) for a, b, _ in dups] == [(names[0], n) for n in names[1:]]
    assert all(r == 0.0 for *_, r in dups)
    assert distinct_view_count(copies, names) == 1
    with pytest.raises(ValueError, match=r"`pixels` holds 1 distinct view; 3 are needed with fx, k3 free.*`fix=`"):
        check_view_count(1, ("fx", "k3"))
    check_view_count(1, ())      # intrinsics held: one view gives the pose


def test_a_near_duplicate_within_noise_and_missing_corners(sample):
    px, names, _, _ = sample
    rng = np.random.default_rng(0)
    near = px[4] + rng.normal(0, 0.05, px[4].shape)          # the board left still, re-detected
    near[:10] = np.nan                                        # and 10 corners not found
    views = np.concatenate([px, near[None]])
    dups = duplicate_views(views, names + ["again05"])
    assert len(dups) == 1 and dups[0][:2] == (names[4], "again05")
    assert dups[0][2] == pytest.approx(0.05 * np.sqrt(2), rel=0.3)   # RMS of a 2-D N(0, 0.05²) difference


def test_a_view_from_an_image_twice_the_size_is_named(sample):
    """Issue 36: one view's corners doubled (as if from 1280 × 960) gave fx 733 ± 6.8, ≈ 29σ off."""
    px, names, X, size = sample
    W, H = size
    for i in (6, 9):      # left07 (0.79 of the median scale), left11 (1.00)
        bad = px.copy()
        bad[i] *= 2.0
        out = corners_outside(bad, size, names)
        assert out and {v for v, *_ in out} == {names[i]}
        expect = np.nonzero((bad[i, :, 0] > W - 0.5) | (bad[i, :, 1] > H - 0.5))[0]
        assert [k for _, k, _, _ in out] == expect.tolist()
    # The scale check names left11 doubled (1.93 of the median by the measure nearer 1); left07 doubled (1.49–1.58)
    # lies within the set's own range of scales (0.77–1.15), so only corners_outside names it.
    assert scale_outliers(np.where(np.arange(13)[:, None, None] == 6, 2 * px, px), X, names) == []
    (name, ratio), = scale_outliers(bad, X, names)
    assert name == names[9] and ratio == pytest.approx(1.93, rel=0.02)


def test_pixels_scaled_far_outside_any_image_are_named(sample):
    """Issue 36: pixel coordinates ×1.5e6 converged at RMS 9.7e6 px with cx 4.7e8."""
    px, names, _, size = sample
    bad = px.copy()
    bad[2] *= 1.5e6
    far = views_far_outside(bad, size, names)
    assert [v for v, _ in far] == [names[2]] and far[0][1] == pytest.approx(1.5e6 * np.max(np.abs(px[2])))
    assert views_far_outside(px * 5, size, names) == []      # outside, but not from another world


def test_bad_arguments_are_named(sample):
    px, names, X, size = sample
    with pytest.raises(ValueError, match="`pixels` must have shape"):
        duplicate_views(px[0], names)
    with pytest.raises(ValueError, match="`names`"):
        corners_outside(px, size, names[:3])
    with pytest.raises(ValueError, match="`object_points`"):
        scale_outliers(px, X[:5], names)


def test_the_batch_screen_flags_exactly_the_rigs_refused_one_by_one(sample):
    """``suspect_rigs`` (a batch at once) against ``refuse_bad_views`` (one rig at a time) on a seeded sweep of
    the sample's corners: random drops, copies, near-copies, scalings and shifts of views."""
    from camfit.calib._view_checks import refuse_bad_views, suspect_rigs

    px, _, X, size = sample
    rng = np.random.default_rng(36)
    rigs = []
    for _ in range(60):
        p = px.astype(np.float64).copy()
        p[rng.random(p.shape[:2]) < 0.1] = np.nan                            # corners not seen
        kind, v, w = rng.integers(0, 5), *rng.choice(len(p), 2, replace=False)
        if kind == 1:
            p[v] = p[w]
        elif kind == 2:
            p[v] = p[w] + rng.normal(0, rng.choice([0.2, 3.0]), p[w].shape)   # within noise, or another pose
        elif kind == 3:
            p[v] = p[v] * rng.choice([0.5, 0.8, 2.0])
        elif kind == 4:
            p[v] += rng.choice([-60.0, 60.0], 2)
        rigs.append(p)
    batch = np.stack(rigs)
    flagged = suspect_rigs(np.broadcast_to(X, batch.shape[:-1] + (3,)), [batch], size)
    refused = []
    for p in rigs:
        try:
            refuse_bad_views(X, {"pixels": p}, size, ["fx"])
            refused.append(False)
        except ValueError:
            refused.append(True)
    np.testing.assert_array_equal(flagged, refused)
    assert 10 < sum(refused) < 50                                             # the sweep holds both kinds


def test_a_board_tilted_away_is_not_from_another_image_size():
    """A board seen at 70° and a third farther than the others is a sound view: its corners' spread shrinks by
    the distance and by about cos 70° along the tilt (0.58× the median: the spread alone would name it), while
    the affine map's stretch across the tilt axis keeps the distance's 0.75×, so the check does not name it.
    Another view's pixels doubled about the image centre are still named, and only they."""
    import cv2

    from camfit.calib import board_object_points

    X = board_object_points(9, 6, 0.025)
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    rng = np.random.default_rng(5)
    poses = [(rng.normal(0, 0.15, 3), np.array([-0.1, -0.06, 0.45])) for _ in range(11)]
    poses.append((np.array([np.radians(70.0), 0.0, 0.0]), np.array([-0.1, -0.06, 0.6])))
    px = np.stack([cv2.projectPoints(X, r, t, K, None)[0].reshape(-1, 2) for r, t in poses])
    names = [f"v{i}" for i in range(len(px))]
    spread = np.sqrt(np.sum(np.var(px, axis=1), -1))
    assert spread[-1] / np.median(spread) < 0.62
    assert scale_outliers(px, X, names) == []
    doubled = px.copy()
    doubled[3] = 2 * (px[3] - [319.5, 239.5]) + [319.5, 239.5]
    assert [n for n, _ in scale_outliers(doubled, X, names)] == ["v3"]
