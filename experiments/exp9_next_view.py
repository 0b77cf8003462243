"""Experiment 9 — the next view: does camfit's choice of board pose shrink the projection uncertainty faster?

A synthetic camera (640 × 480, f ≈ 520 px, radtan5 distortion k1 = −0.25) and an 8 × 6 board (3 cm squares).
Each seed starts from 5 random views (board 35–50 cm away, tilted ~20°, wholly inside the image) and adds
10 more, one at a time, from the same pool of candidate poses (``camfit.calib._next_view.default_candidates``:
board centres over the field of view at three distances, tilted by up to 40° about two axes; those wholly
inside the image), three ways:

- camfit: ``camfit.calib.next_view``'s best (the mean projection uncertainty with the view added, a JᵀJ update);
- random: a candidate drawn at random;
- coverage: the candidate whose corners fall in most of the 10 × 8 image cells no corner has reached yet.

The calibration at every step is the noise-free one (the truth), σ = 0.3 px per corner coordinate, so each
step's mean projection uncertainty (mrcal's method, a point at infinity, over ``MEAN_GRID`` of the image) is
what a calibration from those views would report in expectation; it is the score ``next_view`` gives the
chosen candidate. Writes results/exp9_next_view/{results.md, next_view.png, rows.json}.

    python experiments/exp9_next_view.py              # 20 seeds
    python experiments/exp9_next_view.py --seeds 5    # fewer
    python experiments/exp9_next_view.py --replot     # results.md and the figure again, from rows.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import header, out_dir, table  # noqa: E402

import cv2  # noqa: E402

from camfit.calib import calibrate_camera, next_view  # noqa: E402
from camfit.calib._next_view import default_candidates  # noqa: E402

W, H = 640, 480
K = np.array([[520.0, 0, 318.0], [0, 515.0, 243.0], [0, 0, 1]])
D = np.array([-0.25, 0.08, 1e-3, -5e-4, 0.0])
SIGMA = 0.3
START, ADD = 5, 10


def board():
    gx, gy = np.meshgrid(np.arange(8), np.arange(6))
    return np.stack([gx.ravel() * 0.03, gy.ravel() * 0.03, 0.0 * gx.ravel()], -1)


def random_views(rng, obj, n):
    """``n`` random board poses wholly inside the image (rvecs, tvecs, pixels)."""
    rv, tv, px = [], [], []
    while len(rv) < n:
        r = rng.normal(0, 0.35, 3)
        t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.08, 0.08), rng.uniform(0.35, 0.5)])
        t = t - cv2.Rodrigues(r)[0] @ obj.mean(0)
        uv = cv2.projectPoints(obj, r, t, K, D)[0].reshape(-1, 2)
        if np.all((uv >= 0) & (uv <= [W - 1, H - 1])):
            rv.append(r), tv.append(t), px.append(uv)
    return np.array(rv), np.array(tv), np.array(px)


def truth_calibration(obj, rv, tv, template):
    """The noise-free calibration of views (rv, tv): the fitted template's fields at the truth (its flags)."""
    uv = np.stack([cv2.projectPoints(obj, r, t, K, D)[0].reshape(-1, 2) for r, t in zip(rv, tv)])
    obs = template.observations
    V = len(rv)
    return template._replace(K=K, dist=D, rvecs=rv, tvecs=tv, rms_px=np.asarray(SIGMA * np.sqrt(2.0)),
                             observations=obs._replace(object_points=np.broadcast_to(obj, (V,) + obj.shape),
                                                       weights=np.ones((V, len(obj))))), uv


def coverage_pick(corners, seen_cells, valid):
    """The valid candidate whose corners reach most cells of the 10 × 8 grid that no corner reached."""
    best, gain = None, -1
    for i in np.nonzero(valid)[0]:
        c = corners[i, 0]
        cells = set(zip(np.clip((c[:, 0] / W * 10).astype(int), 0, 9), np.clip((c[:, 1] / H * 8).astype(int), 0, 7)))
        g = len(cells - seen_cells)
        if g > gain:
            best, gain = i, g
    return best


def cells_of(px):
    p = px.reshape(-1, 2)
    return set(zip(np.clip((p[:, 0] / W * 10).astype(int), 0, 9), np.clip((p[:, 1] / H * 8).astype(int), 0, 7)))


def run_seed(seed, obj, template, cand):
    rng = np.random.default_rng(seed)
    rv0, tv0, _ = random_views(rng, obj, START)
    curves = {}
    for way in ("camfit", "random", "coverage"):
        rv, tv = rv0.copy(), tv0.copy()
        cal, uv = truth_calibration(obj, rv, tv, template)
        seen, curve = cells_of(uv), []
        for _ in range(ADD):
            ranked = next_view(cal, cand, n=len(cand[0]), image_size=(W, H))
            if not curve:
                curve.append(ranked.current_px)
            score = {tuple(np.round(t, 12)): (m, c) for t, m, c in zip(ranked.tvecs, ranked.mean_stddev_px,
                                                                       ranked.corners)}
            keys = [tuple(np.round(t, 12)) for t in cand[1]]
            s = np.array([score[k][0] for k in keys])
            corners = np.array([score[k][1] for k in keys])
            valid = np.isfinite(s)
            if way == "camfit":
                i = int(np.argmin(np.where(valid, s, np.inf)))
            elif way == "random":
                i = int(rng.choice(np.nonzero(valid)[0]))
            else:
                i = coverage_pick(corners, seen, valid)
            curve.append(float(s[i]))
            seen |= cells_of(corners[i, 0])
            rv, tv = np.vstack([rv, cand[0][i]]), np.vstack([tv, cand[1][i]])
            cal, _ = truth_calibration(obj, rv, tv, template)
        curves[way] = curve
    return curves


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--replot", action="store_true")
    args = ap.parse_args(argv)
    if args.replot:
        out = out_dir("exp9_next_view")
        return report(json.loads((out / "rows.json").read_text()), out, argv)
    obj = board()
    rv, tv, px = random_views(np.random.default_rng(1000), obj, START)
    template = calibrate_camera(obj, px, (W, H))                 # the flags' tie matrix and the result's form
    cal, _ = truth_calibration(obj, rv, tv, template)
    cand = default_candidates(cal, (W, H))
    rows = [dict(seed=s, **run_seed(s, obj, template, cand)) for s in range(args.seeds)]
    out = out_dir("exp9_next_view")
    (out / "rows.json").write_text(json.dumps(rows))
    report(rows, out, argv)


def views_to_reach(curve, level):
    """The views added until the mean uncertainty is at or below ``level`` (NaN if never)."""
    hit = np.nonzero(np.asarray(curve) <= level)[0]
    return float(hit[0]) if len(hit) else np.nan


def report(rows, out, argv):
    import matplotlib.pyplot as plt

    ways = ("camfit", "random", "coverage")
    mean = {w: np.mean([r[w] for r in rows], 0) for w in ways}
    fig, ax = plt.subplots(figsize=(6.4, 4.2), constrained_layout=True)
    for w in ways:
        ax.plot(np.arange(ADD + 1), mean[w], "o-", label=w)
    ax.set_xlabel(f"views added to the first {START}")
    ax.set_ylabel("mean projection uncertainty [px] (mrcal's method)")
    ax.set_yscale("log")
    ax.set_title(f"next view: mean over {len(rows)} seeds, σ = {SIGMA} px per corner coordinate", fontsize=10)
    ax.legend()
    fig.savefig(out / "next_view.png", dpi=100)
    lines = [f"# Experiment 9: the next view\n\n{header(__file__, argv)}\n",
             table([{"views added": k, **{w: float(mean[w][k]) for w in ways}} for k in range(ADD + 1)],
                   fmt={w: ".4f" for w in ways})]
    ratio = mean["camfit"][ADD] / mean["random"][ADD]
    need = np.array([views_to_reach(r["random"], r["camfit"][ADD // 2]) for r in rows])
    reached = need[np.isfinite(need)]
    lines.append(f"\nAfter {ADD} views, camfit's mean / random's mean: {ratio:.3f} (target ≤ 0.7).\n"
                 f"Random choice reaches, within {ADD} added views, the uncertainty camfit's choice has after "
                 f"{ADD // 2} in {len(reached)} of {len(rows)} seeds"
                 + (f" (after {np.mean(reached):.1f} views on average)" if len(reached) else "") + ".\n")
    (out / "results.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main(sys.argv[1:])
