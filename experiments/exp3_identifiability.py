"""Experiment 3 — frustum identifiability: what 2D projections determine, what they do not, and what depth adds.

Only l/|n|, r/|n|, b/|n|, t/|n| reach the image (CONVENTIONS.md): pixels are
the same for every (n, f) with the same four tangents, so the field-of-view
angles are determined by 2D projections and the near and far planes are not.
Observed depth (NDC z after T_can, ``ndc_z`` in PROBLEM.json) is
z_ndc = (n+f)/(n−f) − 2fn/((n−f)·z), two more numbers per depth: with it n
and f become fittable. This experiment shows all three with the fitter's own
``rank`` / ``unidentifiable`` / ``stddev`` report, and how well f is
determined as the far plane recedes.

    python experiments/exp3_identifiability.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time

import _common
import jax.numpy as jnp
import numpy as np

import camfit
import data_synth
from camfit.fit._result import jacobian

SEED = 3
NEAR, FAR = -0.25, -40.0


def invariance_rows(ds):
    """Pixels and NDC z of the same points for frusta with the same tangents but other (n, f)."""
    fr = ds.frusta["mono"]
    tans = fr[:4] / -fr[4]
    T = ds.T_eye_world(0)
    ref = camfit.project(ds.points, T, fr, ds.image_size)
    rows = []
    for n, f in ((-0.01, -10.0), (-0.1, -100.0), (-1.0, -1000.0), (-0.25, -4.5), (-0.4, -40.0)):
        fr2 = np.concatenate([tans * -n, [n, f]])
        pr = camfit.project(ds.points, T, fr2, ds.image_size)
        rows.append({"n": n, "f": f, "l = n·tan_left": fr2[0],
                     "max |Δ pixel| (px)": float(np.nanmax(np.abs(np.asarray(pr.pixels) - np.asarray(ref.pixels)))),
                     "max |Δ ndc z|": float(np.nanmax(np.abs(np.asarray(pr.ndc)[:, 2] - np.asarray(ref.ndc)[:, 2])))})
    return rows


def fit_case(label, ds, note=""):
    problem, model = ds.fit_problem()
    t = time.perf_counter()
    res = camfit.fit(problem, model)
    d = camfit.result_to_dict(res)
    return label, ds, problem, model, res, d, time.perf_counter() - t, note


def case_row(label, ds, res, d, note):
    truth = ds.truth
    row = {"case": label, "converged": res.converged, "rank": res.rank, "n_free": res.n_free,
           "unidentifiable": ", ".join(res.unidentifiable) or "none"}
    errs, sds = [], []
    for eye, e in d["eyes"].items():
        g = "mono" if eye == "mono" else ("shared" if d["model"]["frustum"] == "shared" else eye)
        for a, tn in (("angle_left", "tan_left"), ("angle_right", "tan_right"), ("angle_up", "tan_up"),
                      ("angle_down", "tan_down")):
            errs.append(abs(np.degrees(e["fov"][a] - truth["eyes"][eye]["fov"][a])))
            s = d["stddev"].get(f"frustum.{g}.{tn}")
            if s is not None:
                sds.append(np.degrees(s / (1 + np.tan(e["fov"][a]) ** 2)))
    row["max fov err (deg)"] = max(errs)
    row["max fov sd (deg)"] = max(sds) if sds else None
    eye0 = next(iter(d["eyes"]))
    g0 = "mono" if eye0 == "mono" else ("shared" if d["model"]["frustum"] == "shared" else eye0)
    for plane, key in (("near", "n"), ("far", "f")):
        row[f"{key} fit"] = d["eyes"][eye0]["frustum"][key]
        row[f"{key} true"] = truth["eyes"][eye0]["frustum"][key]
        row[f"{key} sd"] = d["stddev"].get(f"frustum.{g0}.{plane}")
    row["IPD err (mm)"] = None if d.get("ipd") is None or truth.get("ipd") is None else \
        1e3 * abs(d["ipd"] - truth["ipd"])
    row["note"] = note
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer far planes in the sweep")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    d_out = _common.out_dir("exp3_identifiability")
    t0 = time.perf_counter()
    common = dict(n_points=40, pixel_sigma=0.5, near=NEAR, far=FAR, depth_range=(0.6, 8.0))
    base = data_synth.generate("mono", SEED, **common)
    inv = invariance_rows(base)
    _common.progress("exp3: fits …")
    cases = [
        fit_case("mono, 2D only", base, "n, f held at the defaults −0.1, −100"),
        fit_case("mono + depth σz = 1e-4", data_synth.generate("mono", SEED, depth=True, depth_sigma=1e-4, **common),
                 "start n, f = −0.1, −100"),
        fit_case("mono + depth σz = 1e-3", data_synth.generate("mono", SEED, depth=True, depth_sigma=1e-3, **common)),
        fit_case("stereo, 2D only (per-eye frusta)",
                 data_synth.generate("stereo-rig", SEED, **common), "IPD determined"),
    ]
    left_only = data_synth.generate("stereo-rig", SEED, **common)
    left_only.problem["observations"] = left_only.problem["observations"][:1]
    left_only.problem["model"] = {"stereo": "ipd", "frustum": "shared"}
    cases.append(fit_case("stereo model, left images only", left_only, "one eye cannot tell the IPD"))
    rows = [case_row(c[0], c[1], c[4], c[5], c[7]) for c in cases]
    nulls = [{"case": c[0], "null combinations of J (column-normalised)":
              "; ".join(", ".join(f"{w:+.3g}·{k}" for k, w in comb.items()) for comb in c[4].null_combinations)
              or "none"} for c in cases]
    # singular values of the column-normalised J over the free parameters plus near/far
    svals = {}
    for c in cases[:2]:
        res, prob, model = c[4], c[2], c[3]
        lay = res.layout
        cand = sorted(set(lay.free_index.tolist()) | {row[i] for row in lay.frustum for i in (4, 5)})
        J, *_ = jacobian(jnp.asarray(res.theta), jnp.asarray(res.qref), prob, lay, model, np.array(cand))
        Jn = J / np.maximum(np.linalg.norm(J, axis=0), 1e-300)
        svals[c[0]] = (np.linalg.svd(Jn, compute_uv=False), [lay.names[i] for i in cand])
    # far-plane sweep with observed depth
    fars = [-4.0, -40.0, -400.0, -4000.0] if args.quick else [-2.0, -4.0, -10.0, -40.0, -100.0, -400.0, -1000.0,
                                                             -4000.0, -10000.0]
    sweep = []
    _common.progress(f"exp3: far-plane sweep over {len(fars)} values …")
    for f in fars:
        opts = dict(common, far=f, depth_range=(0.6, min(8.0, 0.9 * -f)))
        ds = data_synth.generate("mono", SEED, depth=True, depth_sigma=1e-4, **opts)
        problem, model = ds.fit_problem()
        res = camfit.fit(problem, model)
        g = "frustum.mono"
        sweep.append({"true f": f, "deepest point (m)": opts["depth_range"][1],
                      "converged": res.converged, "fit f": res.param(f"{g}.far"),
                      "sd f": res.stddev.get(f"{g}.far"), "|err f|/|f|": abs(res.param(f"{g}.far") - f) / -f,
                      "sd f / |f|": None if res.stddev.get(f"{g}.far") is None else res.stddev[f"{g}.far"] / -f,
                      "fit n": res.param(f"{g}.near"), "sd n": res.stddev.get(f"{g}.near"),
                      "unidentifiable": ", ".join(res.unidentifiable) or "none"})
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(12, 4.4))
    for (label, (s, names)), mk in zip(svals.items(), ("o-", "s-")):
        axs[0].semilogy(np.arange(1, len(s) + 1), np.maximum(s, 1e-18), mk, label=f"{label} ({len(names)} columns)")
    axs[0].axhline(1e-8 * max(max(v[0]) for v in svals.values()), color="k", ls=":", lw=1,
                   label="rank threshold (1e-8·s_max)")
    axs[0].set_xlabel("index")
    axs[0].set_ylabel("singular value of column-normalised J")
    axs[0].set_title("free parameters + near/far: 2D only vs with depth")
    axs[0].legend(fontsize=8)
    ff = np.array([-r["true f"] for r in sweep])
    axs[1].loglog(ff, [r["sd f / |f|"] or np.nan for r in sweep], "o-", label="sd(f)/|f| (fitter's report)")
    axs[1].loglog(ff, [max(r["|err f|/|f|"], 1e-12) for r in sweep], "x", label="|error f|/|f|")
    axs[1].loglog(ff, [(r["sd n"] or np.nan) / -NEAR for r in sweep], "s--", label="sd(n)/|n|")
    axs[1].set_xlabel("|f| (m), true far plane")
    axs[1].set_ylabel("relative")
    axs[1].set_title(f"with depth (σz = 1e-4): how well n and f are determined (n = {NEAR})")
    axs[1].legend(fontsize=8)
    for ax in axs:
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(d_out / "identifiability.png", dpi=110)
    plt.close(fig)
    text = (f"Scenes from data_synth (seed {SEED}): a camera ({base.image_size[0]}×{base.image_size[1]} px, asymmetric "
            f"frustum with n = {NEAR}, f = {FAR}), 40 points 0.6–8 m away, σ = 0.5 px; the stereo cases a headset "
            "with mirrored per-eye frusta and the same near/far. Each row is one `camfit.fit` with no initial guess; "
            "rank, n_free, unidentifiable and the standard deviations are the fitter's own report (rank counts the "
            "free parameters plus near/far held only for want of depth). With depth the fitter frees n and f and "
            "starts them at −0.1 and −100.")
    sections = [
        ("1. Projections do not see n and f",
         "The same points through frusta with the same four tangents and other (n, f) "
         "(camfit.project):\n\n" + _common.table(inv, fmt={"n": "g", "f": "g", "l = n·tan_left": ".4g",
                                                          "max |Δ pixel| (px)": ".2g", "max |Δ ndc z|": ".3g"})),
        ("2. What the fitter reports", text + "\n\n" + _common.table(rows, list(rows[0]), {
            "max fov err (deg)": ".2g", "max fov sd (deg)": ".2g", "n fit": ".5g", "n true": "g", "n sd": ".2g",
            "f fit": ".5g", "f true": "g", "f sd": ".2g", "IPD err (mm)": ".3g"}) + "\n" + _common.table(nulls)),
        ("3. Depth and a receding far plane",
         "Mono camera with depth (σz = 1e-4), n = " f"{NEAR}, far plane swept; the scene's deepest point is "
         "kept inside the frustum.\n\n" + _common.table(sweep, list(sweep[0]), {
             "true f": "g", "fit f": ".6g", "sd f": ".3g", "|err f|/|f|": ".2g", "sd f / |f|": ".2g",
             "fit n": ".6g", "sd n": ".2g", "deepest point (m)": ".3g"})),
        ("Figure", "![identifiability](identifiability.png)"),
    ]
    _common.write_markdown(d_out, "Experiment 3: frustum identifiability", _common.header(__file__, argv), sections)
    _common.progress(f"exp3 done in {time.perf_counter() - t0:.0f} s → {d_out}")


if __name__ == "__main__":
    main()
