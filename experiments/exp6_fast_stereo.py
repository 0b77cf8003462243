"""Experiment 6 — the fast stereo calibration across lenses: does it reach OpenCV's optimum, from no guess?

Synthetic stereo rigs (a 9 × 6 board, 25 mm squares, 640 × 480, baseline 65 mm,
0.2 px corner noise) with four kinds of lens: normal (f 600 px, barrel), wide
(f 330 px, k1 −0.4), pincushion (f 700 px, k1 +0.3) and long (f 2000 px, board
at 1.5 m, near-affine views). Each rig is calibrated from scratch by
``camfit.calib.calibrate_stereo`` (float64 and float32) and by
cv2.stereoCalibrate (flags 0: its own start; with its default criteria, and
with tight ones — 1000 iterations, ε 1e-15 — to find its optimum). The table
gives the share of fits that converged, the largest RMS excess over OpenCV's
tight optimum (negative: camfit lower), the median error of fx against the
truth, the iterations and the warm times (camfit, stereoCalibrate default).
Writes results/exp6_fast_stereo/{results.md, rms_excess.png}.

    python experiments/exp6_fast_stereo.py            # 10 rigs per lens
    python experiments/exp6_fast_stereo.py --quick    # 3 rigs per lens
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import header, out_dir, progress, table, write_markdown  # noqa: E402

import cv2  # noqa: E402
import jax  # noqa: E402

from camfit.calib import calibrate_stereo  # noqa: E402

SIZE = (640, 480)
LENSES = {
    "normal": (600.0, [-0.2, 0.08, 0.0, 0.0, 0.0], 0.45),
    "wide (k1 −0.4)": (330.0, [-0.4, 0.15, 0.001, -0.001, -0.03], 0.45),
    "pincushion (k1 +0.3)": (700.0, [0.3, 0.2, 0.0, 0.0, 0.0], 0.45),
    "long (f 2000 px)": (2000.0, [-0.1, 0.0, 0.0, 0.0, 0.0], 1.5),
}


def rig(seed, f, dist, depth, n_views=10, noise=0.2):
    """Board corners in both cameras of a rig; every corner inside both images."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(9), np.arange(6)), -1).reshape(-1, 2) * 0.025
    obj = np.column_stack([g, np.zeros(len(g))]).astype(np.float32).astype(np.float64)   # as OpenCV gets it
    K1 = np.array([[f, 0, 320.0 + rng.normal(0, 4)], [0, f * 0.998, 240.0 + rng.normal(0, 4)], [0, 0, 1]])
    K2 = np.array([[f * 1.01, 0, 322.0], [0, f * 1.005, 238.0], [0, 0, 1]])
    D1, D2 = np.array(dist), np.array(dist) * 0.9
    Rs = cv2.Rodrigues(np.array([0.01, -0.03, 0.005]))[0]
    Ts = np.array([-0.065, 0.001, 0.002])
    L, R = [], []
    while len(L) < n_views:
        rv = rng.normal(0, 0.35, 3) + np.array([np.pi, 0, 0])
        Rv = cv2.Rodrigues(rv)[0]
        tv = -Rv @ obj.mean(0) + np.array([rng.normal(0, 0.05), rng.normal(0, 0.04), depth]) + rng.normal(0, 0.02, 3)
        lp = cv2.projectPoints(obj, rv, tv, K1, D1)[0].reshape(-1, 2)
        rp = cv2.projectPoints(obj, cv2.Rodrigues(Rs @ Rv)[0], Rs @ tv + Ts, K2, D2)[0].reshape(-1, 2)
        if np.all((lp > 0) & (lp < SIZE)) and np.all((rp > 0) & (rp < SIZE)):
            L.append(lp + rng.normal(0, noise, lp.shape))
            R.append(rp + rng.normal(0, noise, rp.shape))
    # Rounded to float32, as OpenCV takes them, so that both see the same corners.
    L = np.stack(L).astype(np.float32).astype(np.float64)
    R = np.stack(R).astype(np.float32).astype(np.float64)
    return obj, L, R, K1


def best_ms(fn, n=5):
    fn()
    best = np.inf
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main(argv):
    quick = "--quick" in argv
    n_rigs = 3 if quick else 10
    d = out_dir("exp6_fast_stereo")
    rows, excess = [], {}
    for lens, (f, dist, depth) in LENSES.items():
        per = {"float64": [], "float32": []}
        for seed in range(n_rigs):
            obj, L, R, K1 = rig(seed, f, dist, depth)
            O = [obj.astype(np.float32).reshape(-1, 1, 3)] * len(L)
            Lc = [x.astype(np.float32).reshape(-1, 1, 2) for x in L]
            Rc = [x.astype(np.float32).reshape(-1, 1, 2) for x in R]
            tight = cv2.stereoCalibrate(O, Lc, Rc, None, None, None, None, SIZE, flags=0,
                                        criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 1000, 1e-15))
            dflt = cv2.stereoCalibrate(O, Lc, Rc, None, None, None, None, SIZE, flags=0)
            ms_cv = best_ms(lambda: cv2.stereoCalibrate(O, Lc, Rc, None, None, None, None, SIZE, flags=0), 3)
            for dt in per:
                res = jax.block_until_ready(calibrate_stereo(obj, L, R, SIZE, dtype=dt))
                ms = best_ms(lambda dt=dt: jax.block_until_ready(calibrate_stereo(obj, L, R, SIZE, dtype=dt)))
                per[dt].append(dict(conv=bool(res.converged), it=int(res.iterations),
                                    excess=float(res.rms_px) - tight[0], excess_default=float(res.rms_px) - dflt[0],
                                    fx_err=abs(float(res.K_left[0, 0]) - K1[0, 0]),
                                    fx_err_cv=abs(tight[1][0, 0] - K1[0, 0]), ms=ms, ms_cv=ms_cv))
            progress(f"{lens}: rig {seed + 1}/{n_rigs}")
        for dt, rs in per.items():
            ex = np.array([r["excess"] for r in rs])
            excess[(lens, dt)] = ex
            rows.append({
                "lens": lens, "dtype": dt, "rigs": len(rs),
                "converged": f"{sum(r['conv'] for r in rs)}/{len(rs)}",
                "max RMS − OpenCV tight (px)": float(ex.max()),
                "max RMS − OpenCV default (px)": float(max(r["excess_default"] for r in rs)),
                "median |fx − truth| camfit / OpenCV (px)":
                    f"{np.median([r['fx_err'] for r in rs]):.3g} / {np.median([r['fx_err_cv'] for r in rs]):.3g}",
                "median iterations": float(np.median([r["it"] for r in rs])),
                "median ms camfit / stereoCalibrate": f"{np.median([r['ms'] for r in rs]):.2f} / "
                                                      f"{np.median([r['ms_cv'] for r in rs]):.2f}",
            })
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.8), constrained_layout=True)
    labels = []
    for i, ((lens, dt), ex) in enumerate(excess.items()):
        ax.plot(np.full(len(ex), i), np.sign(ex) * np.log10(1 + np.abs(ex) * 1e12), "o", ms=4,
                color="C0" if dt == "float64" else "C1")
        labels.append(f"{lens}\n{dt}")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, fontsize=7)
    ax.set_ylabel("sign · log10(1 + |RMS excess| / 1e-12 px)")
    ax.set_title("camfit's RMS minus OpenCV's tight optimum (below 0: camfit lower)")
    fig.savefig(d / "rms_excess.png", dpi=90)
    plt.close(fig)
    text = table(rows, fmt={"max RMS − OpenCV tight (px)": ".2e", "max RMS − OpenCV default (px)": ".2e",
                            "median iterations": ".0f"})
    notes = ("- From no guess (the closed-form start inside the compiled call) camfit reached OpenCV's optimum on "
             "every rig where the row says so; a positive maximum excess is a rig where it stopped above "
             "OpenCV's optimum (a local minimum or an early stop).\n"
             "- OpenCV's default criteria (30 iterations, ε 1e-6) stop short: the 'default' column is camfit "
             "against that.\n"
             "- float32 fits compute the residuals in float32: their RMS differs from the float64 optimum by up "
             "to ~1e-6 px either way (the residuals themselves are rounded).\n"
             "- Before session 2's fix of the focal start (`camfit.fit._init.focal_from_homographies`, which "
             "always fell back to a 60° view), one of five long-lens rigs stopped at RMS 0.685 px against "
             "OpenCV's 0.277.")
    p = write_markdown(d, "Experiment 6 — the fast stereo calibration across lenses",
                       header(__file__, argv), [("Results", text), ("Notes", notes),
                                                ("Figure", "![](rms_excess.png)")])
    print(p.read_text())


if __name__ == "__main__":
    main(sys.argv[1:])
