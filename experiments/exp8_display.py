"""Experiment 8 — head-mounted display calibration: how many alignments does each model need?

Synthetic SPAAM sessions (``data_synth.alignment_sessions``: a virtual screen
1–3 m in front of each eye, 1280 × 1024 px, 30–40° wide; the eyes moving 3–10 mm
between wearings, one wearing in five with a 1° slip; points at 0.15–2 m;
Student-t (3 dof) alignment noise of standard deviation 2–5 px; IPD 55–75 mm).
Each session has 40 alignments per eye: the first 20 are the ones a wearer
would make, the last 20 are held out.

A. Held-out prediction against the number of alignments k used (2, 3, 4, 6, 8,
   10, 20, the first k of the session), per eye: SPAAM's algebraic DLT
   (``model="dlt", refine=False``), the DLT refined geometrically
   (``model="dlt"``), the chapter's frustum (``model="frustum"``) and the
   "screen" re-calibration (``model="screen", screen=...``) with the screens
   fitted on the *other* sessions of the same headset (leave one session out;
   all 20 alignments of each), with the prior on the eye centre that those
   wearings give (the default), without it, and with the Huber loss (5 px). Error = RMS over the 20 held-out alignments of
   the predicted pixel against the observed one (what a wearer would see) and
   against the noise-free one; the eye centre's and the IPD's error against the
   truth. Medians over sessions and eyes.
B. Leave-one-out over each session's 20 alignments (fit 19, predict the 20th)
   for the per-session models: the DLT, the refined DLT (the frustum with a
   skew term), the frustum, and the frustum with the Huber loss (5 px).

Writes results/exp8_display/{results.md, prediction.png, eye_ipd.png, loo.png}.

C. (``--next``) The next alignment (``camfit.display.next_alignment``): per wearing (one headset each), model
   "frustum", held-out error against the clicks per eye, for the recorded order (the first k of the 20) and the
   ranked order: the first 6 recorded (the least the model fits), then each click where ``next_alignment``
   asks for it (re-fitted after each; at the tracked points' depths 0.15, 1.075 or 2 m), made by the true eye
   with the session's noise (a fit that failed takes the next recorded click instead). Writes
   results/exp8_display/next_alignment/{results.md, next_alignment.png, rows.json.gz}.

    python experiments/exp8_display.py            # 4 headsets × 10 sessions
    python experiments/exp8_display.py --quick    # 1 headset × 5 sessions
    python experiments/exp8_display.py --replot   # the figures again, from results/exp8_display/rows.json.gz
    python experiments/exp8_display.py --next     # part C: 20 wearings (--next --smoke: 2)
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import header, out_dir, progress, table, write_markdown  # noqa: E402

import camfit  # noqa: E402
import data_synth  # noqa: E402

SIZE = (1280, 1024)
KS = (2, 3, 4, 6, 8, 10, 20)
N_FIT, N_HELD = 20, 20
EYES = ("left", "right")
METHODS = ("DLT (SPAAM)", "DLT refined", "frustum", "screen (re-cal.)", "screen (re-cal., no prior)",
           "screen (re-cal., huber)")
LOO_METHODS = ("DLT (SPAAM)", "DLT refined", "frustum", "frustum (huber)")


def rms(a, b):
    """RMS pixel error; infinite when a prediction is NaN (a held-out point behind the fitted eye)."""
    v = float(np.sqrt(np.mean(np.sum((a - b) ** 2, -1))))
    return v if np.isfinite(v) else float("inf")


def sub(session, first, last):
    return {e: {k: np.asarray(v[k])[first:last] for k in ("points", "pixels")} for e, v in session.items()}


def fit_method(method, sessions, screens=None):
    if method == "DLT (SPAAM)":
        return camfit.calibrate_display(sessions, SIZE, model="dlt", refine=False)
    if method == "DLT refined":
        return camfit.calibrate_display(sessions, SIZE, model="dlt")
    if method == "frustum":
        return camfit.calibrate_display(sessions, SIZE, model="frustum")
    if method == "frustum (huber)":
        return camfit.calibrate_display(sessions, SIZE, model="frustum", loss="huber", loss_scale=5.0)
    loss = "huber" if "huber" in method else "linear"
    return camfit.calibrate_display(sessions, SIZE, model="screen", screen=screens, loss=loss, loss_scale=5.0,
                                    eye_prior="no prior" not in method)


def part_a(ds, hs, rows, screen_rows):
    n = len(ds.sessions)
    for i in range(n):
        others = [sub(ds.sessions[j], 0, N_FIT) for j in range(n) if j != i]
        t0 = time.perf_counter()
        scr = camfit.calibrate_display(others, SIZE, model="screen")
        t_screen = time.perf_counter() - t0
        for e in EYES:
            s = scr.screens[e]
            screen_rows.append(dict(headset=hs, session=i, eye=e, fitted=s.distance, truth=ds.screens[e]["distance"],
                                    sd=s.stddev.get("distance"), converged=scr.converged, time_s=t_screen))
        for k in KS:
            fit = [sub(ds.sessions[i], 0, k)]
            for m in METHODS:
                if not m.startswith("screen") and k < 6:
                    continue
                t0 = time.perf_counter()
                r = fit_method(m, fit, scr.screens)
                dt = time.perf_counter() - t0
                for e in EYES:
                    de = r.sessions[0][e]
                    X = ds.sessions[i][e]["points"][N_FIT:]
                    pred = de.project(X)
                    true_ipd = np.linalg.norm(ds.eye_positions[i]["left"] - ds.eye_positions[i]["right"])
                    rows.append(dict(headset=hs, session=i, eye=e, k=k, method=m,
                                     held_obs=rms(pred, ds.sessions[i][e]["pixels"][N_FIT:]),
                                     held_true=rms(pred, ds.pixels_true[i][e][N_FIT:]),
                                     eye_mm=1000 * np.linalg.norm(de.eye_position - ds.eye_positions[i][e]),
                                     ipd_mm=1000 * abs(r.ipd[0] - true_ipd), converged=de.converged, time_s=dt,
                                     slipped=ds.slipped[i], noise=ds.noise_px[i]))


def part_b(ds, hs, loo_rows):
    for i, s in enumerate(ds.sessions):
        folds = []
        for j in range(N_FIT):
            keep = np.r_[0:j, j + 1:N_FIT]
            folds.append({e: {k: np.asarray(v[k])[keep] for k in ("points", "pixels")} for e, v in s.items()})
        for m in LOO_METHODS:
            r = fit_method(m, folds)
            for e in EYES:
                pred = np.stack([r.sessions[j][e].project(s[e]["points"][j:j + 1])[0] for j in range(N_FIT)])
                err = np.linalg.norm(pred - s[e]["pixels"][:N_FIT], axis=-1)
                err = np.where(np.isfinite(err), err, np.inf)
                loo_rows.append(dict(headset=hs, session=i, eye=e, method=m, loo_rms=float(np.sqrt(np.mean(err ** 2))),
                                     loo_median=float(np.median(err))))


def medians(rows, key):
    out = {}
    for m in METHODS:
        for k in KS:
            v = [r[key] for r in rows if r["method"] == m and r["k"] == k]
            if v:
                out[(m, k)] = float(np.median(v))
    return out


NEXT_SEEDS = 20
NEXT_FIRST, NEXT_LAST = 6, 20     # clicks per eye: the frustum's least (its DLT start), the recorded session's all
NEXT_TAIL_DOF = 3.0               # the clicks' Student-t noise, as data_synth's alignments
NEXT_DEPTHS = (0.15, 1.075, 2.0)  # m: the depths asked for, data_synth's range of tracked points (its ends, middle)


def true_eyes(ds, i):
    """Session i's true eyes (``DisplayEye``, no fit) from data_synth's screens and eye centres."""
    out = {}
    for e, c in ds.screens.items():
        p = ds.eye_positions[i][e]
        out[e] = camfit.display.DisplayScreen.from_corners(c["lower_left"], c["lower_right"], c["upper_left"], SIZE,
                                                           p, e).eye_at(p)
    return out


def held_errors(cal, ds, e):
    """(RMS px against the held-out alignments' noise-free pixels, against the observed ones) of eye e."""
    pred = cal.sessions[0][e].project(ds.sessions[0][e]["points"][N_FIT:])
    return rms(pred, ds.pixels_true[0][e][N_FIT:]), rms(pred, ds.sessions[0][e]["pixels"][N_FIT:])


def ranked_wearing(seed, rows, picks):
    """One wearing's recorded and ranked orders (module docstring, C): a row per eye, order and click count."""
    ds = data_synth.alignment_sessions(seed, n_sessions=1, n_alignments=N_FIT + N_HELD)
    truth, rng = true_eyes(ds, 0), np.random.default_rng([seed, 2])
    for k in range(NEXT_FIRST, NEXT_LAST + 1):
        cal = camfit.calibrate_display([sub(ds.sessions[0], 0, k)], SIZE, model="frustum")
        for e in EYES:
            rows.append(dict(seed=seed, eye=e, order="recorded", k=k, **dict(zip(("held_true", "held_obs"),
                                                                                held_errors(cal, ds, e)))))
    sess, spare = sub(ds.sessions[0], 0, NEXT_FIRST), dict.fromkeys(EYES, NEXT_FIRST)   # the unused recorded clicks
    for k in range(NEXT_FIRST, NEXT_LAST + 1):
        cal = camfit.calibrate_display([sess], SIZE, model="frustum")
        for e in EYES:
            rows.append(dict(seed=seed, eye=e, order="ranked", k=k, **dict(zip(("held_true", "held_obs"),
                                                                              held_errors(cal, ds, e)))))
        if k == NEXT_LAST:
            break
        asked = {e: ask(cal, sess, e) for e in EYES}
        for e, nxt in asked.items():
            if nxt is None:       # a failed fit: the wearer makes the next recorded click instead
                j = spare[e]
                spare[e] += 1
                X, px = ds.sessions[0][e]["points"][j:j + 1], ds.sessions[0][e]["pixels"][j:j + 1]
                picks.append(dict(seed=seed, eye=e, k=k + 1, fallback=True))
            else:
                X = camfit.display._next.points_under(truth[e], nxt.pixels, nxt.depths)
                err = rng.standard_t(NEXT_TAIL_DOF, (1, 2)) / np.sqrt(NEXT_TAIL_DOF / (NEXT_TAIL_DOF - 2))
                px = nxt.pixels + ds.noise_px[0] * err
                picks.append(dict(seed=seed, eye=e, k=k + 1, u=float(nxt.pixels[0, 0]), v=float(nxt.pixels[0, 1]),
                                  depth=float(nxt.depths[0]), predicted_px=float(nxt.mean_stddev_px[0]),
                                  current_px=nxt.current_px, fallback=False))
            sess[e] = {"points": np.concatenate([sess[e]["points"], X]),
                       "pixels": np.concatenate([sess[e]["pixels"], px])}


def ask(cal, sess, e):
    """``next_alignment`` for eye e, or None where the fit failed (not converged, or the ranking refuses it)."""
    if not cal.sessions[0][e].converged:
        return None
    try:
        return camfit.display.next_alignment(cal, sessions=[sess], eye=e, depths=NEXT_DEPTHS)
    except ValueError:
        return None


def clicks_to_reach(med, order, target):
    """The fewest clicks at which ``order``'s median error is at or below ``target`` (None: not within 20)."""
    return next((k for k in range(NEXT_FIRST, NEXT_LAST + 1) if med[(order, k)] <= target), None)


def next_run(argv):
    """Part C (module docstring): the ranked against the recorded order over ``NEXT_SEEDS`` wearings."""
    seeds = range(300, 300 + (2 if "--smoke" in argv else NEXT_SEEDS))
    d = out_dir("exp8_display/next_alignment")
    rows, picks, t0 = [], [], time.perf_counter()
    for s in seeds:
        ranked_wearing(s, rows, picks)
        progress(f"wearing {s}: done ({time.perf_counter() - t0:.0f} s)")
    ks = range(NEXT_FIRST, NEXT_LAST + 1)
    med = {key: {(o, k): float(np.median([r[key] for r in rows if r["order"] == o and r["k"] == k]))
                 for o in ("recorded", "ranked") for k in ks} for key in ("held_true", "held_obs")}
    curve = [dict(clicks=k, **{f"{o}_{key}": med[key][(o, k)] for key in ("held_true", "held_obs")
                               for o in ("recorded", "ranked")}) for k in ks]
    reach = [dict(against=key, recorded_clicks=kr, target_px=med[key][("recorded", kr)],
                  ranked_clicks=clicks_to_reach(med[key], "ranked", med[key][("recorded", kr)]))
             for key in ("held_true", "held_obs") for kr in (10, 15, 20)]
    n_eyes = len(seeds) * len(EYES)
    sections = [
        ("What is measured", __doc__.split("\n\n")[4]),
        ("Clicks to reach the recorded order's error", table(reach, None, {"target_px": ".2f"})
         + f"\n`target_px`: the recorded order's median held-out RMS (px, {n_eyes} eyes) after `recorded_clicks`; "
           "`ranked_clicks`: the fewest clicks after which the ranked order's median is at or below it "
           "(`held_true`: against the noise-free pixels; `held_obs`: the observed ones).\n"),
        ("Held-out RMS error per click (px, median over eyes)",
         table(curve, None, {c: ".2f" for c in curve[0] if c != "clicks"})),
        ("Time", f"The whole run {time.perf_counter() - t0:.0f} s ({len(picks)} ranked clicks, of which "
                 f"{sum(p['fallback'] for p in picks)} fell back to the next recorded click: a fit that did not "
                 "converge, or put the eye's alignments behind it, has no uncertainty to rank by).\n"),
    ]
    write_markdown(d, "Experiment 8, part C — the next alignment to ask the wearer for", header(__file__, argv),
                   sections)
    import gzip
    import json

    with gzip.open(d / "rows.json.gz", "wt") as f:
        json.dump(dict(rows=rows, picks=picks), f, default=float)
    next_figure(d, rows, picks, med, n_eyes)
    progress(f"wrote {d}/results.md")


def next_figure(d, rows, picks, med, n_eyes):
    """next_alignment.png: the held-out error per click of both orders (median, quartiles), and the ranked picks."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, NullFormatter, ScalarFormatter

    ks = np.arange(NEXT_FIRST, NEXT_LAST + 1)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4), constrained_layout=True)
    for ax, key, title in ((axes[0], "held_true", "against the noise-free pixels"),
                           (axes[1], "held_obs", "against the observed pixels")):
        for o, c in (("recorded", "C3"), ("ranked", "C0")):
            q = np.array([np.percentile([r[key] for r in rows if r["order"] == o and r["k"] == k], [25, 75])
                          for k in ks])
            ax.fill_between(ks, q[:, 0], q[:, 1], color=c, alpha=0.15, lw=0)
            ax.plot(ks, [med[key][(o, k)] for k in ks], "o-", color=c, ms=4,
                    label=f"{o} order (median, quartiles)")
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(FixedLocator([1, 1.5, 2, 3, 5, 7, 10, 15, 20, 30]))
        ax.yaxis.set_major_formatter(ScalarFormatter())
        ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("clicks (alignments) per eye")
        ax.set_ylabel("held-out RMS error (px)")
        ax.set_title(title, fontsize=10)
        ax.set_xticks(ks[::2])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    ax = axes[2]
    picks = [p for p in picks if not p["fallback"]]
    sc = ax.scatter([p["u"] for p in picks], [p["v"] for p in picks], c=[p["depth"] for p in picks], s=14,
                    cmap="viridis", alpha=0.6, vmin=min(NEXT_DEPTHS), vmax=max(NEXT_DEPTHS))
    fig.colorbar(sc, ax=ax, label="depth asked for (m)", ticks=NEXT_DEPTHS)
    ax.set_xlim(0, SIZE[0])
    ax.set_ylim(SIZE[1], 0)
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title("where the ranked clicks were asked for (display pixels)", fontsize=10)
    fig.suptitle(f"Model \"frustum\": the recorded order against next_alignment's ({n_eyes} eyes, "
                 f"{NEXT_FIRST} recorded clicks first)", fontsize=11)
    fig.savefig(d / "next_alignment.png", dpi=90)
    plt.close(fig)


def main(argv):
    if "--next" in argv:
        next_run(argv)
        return
    if "--replot" in argv:     # redraw the figures from the last run's rows.json.gz
        import gzip
        import json

        d = out_dir("exp8_display")
        with gzip.open(d / "rows.json.gz", "rt") as f:
            raw = json.load(f)
        n_units = len({(r["headset"], r["session"], r["eye"]) for r in raw["part_a"]})
        figures(d, raw["part_a"], raw["loo"], n_units)
        return
    quick = "--quick" in argv
    n_headsets, n_sessions = (1, 5) if quick else (4, 10)
    if "--smoke" in argv:     # a check that the script runs (1 headset × 3 sessions)
        n_headsets, n_sessions = 1, 3
    d = out_dir("exp8_display")
    rows, screen_rows, loo_rows = [], [], []
    t_all = time.perf_counter()
    for hs in range(n_headsets):
        ds = data_synth.alignment_sessions(100 + hs, n_sessions=n_sessions, n_alignments=N_FIT + N_HELD)
        progress(f"headset {hs}: ipd {ds.ipd * 1000:.1f} mm, screens at "
                 f"{ds.screens['left']['distance']:.2f} / {ds.screens['right']['distance']:.2f} m")
        part_a(ds, hs, rows, screen_rows)
        progress(f"  part A done ({time.perf_counter() - t_all:.0f} s)")
        part_b(ds, hs, loo_rows)
        progress(f"  part B done ({time.perf_counter() - t_all:.0f} s)")
    n_units = n_headsets * n_sessions * 2
    med_obs, med_true = medians(rows, "held_obs"), medians(rows, "held_true")
    med_eye, med_ipd = medians(rows, "eye_mm"), medians(rows, "ipd_mm")
    ipd_rows = [r for r in rows if r["eye"] == "left"]
    med_ipd = {}
    for m in METHODS:
        for k in KS:
            v = [r["ipd_mm"] for r in ipd_rows if r["method"] == m and r["k"] == k]
            if v:
                med_ipd[(m, k)] = float(np.median(v))
    conv = {(m, k): float(np.mean([r["converged"] for r in rows if r["method"] == m and r["k"] == k]))
            for m in METHODS for k in KS if any(r["method"] == m and r["k"] == k for r in rows)}

    def grid(med, fmt):
        out = []
        for m in METHODS:
            row = {"method": m}
            for k in KS:
                row[f"k={k}"] = med.get((m, k))
            out.append(row)
        return table(out, ["method"] + [f"k={k}" for k in KS], {f"k={k}": fmt for k in KS})

    # Done-when checks (median over sessions and eyes, held-out against the observed pixels).
    s4, s2 = med_obs[("screen (re-cal.)", 4)], med_obs[("screen (re-cal.)", 2)]
    d10, d8 = med_obs[("DLT (SPAAM)", 10)], med_obs[("DLT (SPAAM)", 8)]
    t4, t2 = med_true[("screen (re-cal.)", 4)], med_true[("screen (re-cal.)", 2)]
    e10, e8 = med_true[("DLT (SPAAM)", 10)], med_true[("DLT (SPAAM)", 8)]
    checks = [
        dict(claim="screen re-cal. from 4 ≤ DLT from 10 (observed)", screen=s4, dlt=d10, holds=str(s4 <= d10)),
        dict(claim="screen re-cal. from 2 ≤ DLT from 8 (observed)", screen=s2, dlt=d8, holds=str(s2 <= d8)),
        dict(claim="screen re-cal. from 4 ≤ DLT from 10 (noise-free)", screen=t4, dlt=e10, holds=str(t4 <= e10)),
        dict(claim="screen re-cal. from 2 ≤ DLT from 8 (noise-free)", screen=t2, dlt=e8, holds=str(t2 <= e8)),
    ]
    # Part B per session and eye.
    by = {}
    for r in loo_rows:
        by.setdefault((r["headset"], r["session"], r["eye"]), {})[r["method"]] = r["loo_rms"]
    geo = ("DLT refined", "frustum", "frustum (huber)")
    best_le_dlt = sum(min(v[m] for m in geo) <= v["DLT (SPAAM)"] for v in by.values())
    worst = max(min(v[m] for m in geo) - v["DLT (SPAAM)"] for v in by.values())
    best_l2_le_dlt = sum(min(v["frustum"], v["DLT refined"]) <= v["DLT (SPAAM)"] for v in by.values())
    each = {m: sum(v[m] <= v["DLT (SPAAM)"] for v in by.values()) for m in geo}
    fr_le_ref = sum(v["frustum"] <= v["DLT refined"] for v in by.values())
    loo_tab = []
    for m in LOO_METHODS:
        v = [r["loo_rms"] for r in loo_rows if r["method"] == m]
        w = [r["loo_median"] for r in loo_rows if r["method"] == m]
        loo_tab.append(dict(method=m, median_loo_rms=float(np.median(v)), mean_loo_rms=float(np.mean(v)),
                            median_loo_median=float(np.median(w)),
                            le_dlt="—" if m == "DLT (SPAAM)" else f"{each[m]}/{len(by)}"))
    scr_tab = [dict(headset=h, eye=e,
                    fitted=f"{np.median([r['fitted'] for r in screen_rows if r['headset'] == h and r['eye'] == e]):.3f}",
                    sd=f"{np.median([r['sd'] for r in screen_rows if r['headset'] == h and r['eye'] == e and r['sd']]):.3f}",
                    truth=f"{screen_rows[[r['headset'] == h and r['eye'] == e for r in screen_rows].index(True)]['truth']:.3f}",
                    converged=f"{np.mean([r['converged'] for r in screen_rows if r['headset'] == h]):.2f}")
               for h in range(n_headsets) for e in EYES]
    t_screen = np.median([r["time_s"] for r in screen_rows])
    t_recal = np.median([r["time_s"] for r in rows if r["method"] == "screen (re-cal.)" and r["k"] > 2])
    elapsed = time.perf_counter() - t_all

    sections = [
        ("What is measured", __doc__.split("\n\n", 2)[1] + "\n\n" + __doc__.split("\n\n", 3)[2]),
        ("Done-when checks", table(checks, ["claim", "screen", "dlt", "holds"], {"screen": ".2f", "dlt": ".2f"})
         + f"\n({n_units} eyes: {n_headsets} headsets × {n_sessions} sessions × 2 eyes; RMS px over the 20 held-out "
           "alignments, median over eyes; `inf`: a fit that puts a held-out point behind the eye.)\n"),
        ("Held-out error against the observed pixels (px, median)", grid(med_obs, ".2f")),
        ("Held-out error against the noise-free pixels (px, median)", grid(med_true, ".2f")),
        ("Eye centre error (mm, median)", grid(med_eye, ".2f")),
        ("IPD error (mm, median over sessions)", grid(med_ipd, ".2f")),
        ("Share of fits that converged", grid(conv, ".2f")),
        ("Leave-one-out over each session's 20 alignments (px)",
         table(loo_tab, None, {c: ".2f" for c in ("median_loo_rms", "mean_loo_rms", "median_loo_median")})
         + f"\n`le_dlt`: eyes (of {len(by)}, per session) whose leave-one-out RMS is ≤ SPAAM's DLT's. The best "
           f"per-session geometric model (of the refined DLT, the frustum and the frustum with Huber) is ≤ the DLT "
           f"in {best_le_dlt}/{len(by)} (largest excess {worst:+.3f} px); of the two least-squares ones in "
           f"{best_l2_le_dlt}/{len(by)}. The frustum is ≤ the refined DLT (the frustum with a skew term) in "
           f"{fr_le_ref}/{len(by)}: these data (zero skew) do not need the skew term.\n"),
        (f"Screen distance from the reference eye (m): fitted on {n_sessions - 1} sessions (median over the "
         "leave-one-out folds)",
         table(scr_tab) + "\nThe eyes move only 3–10 mm between wearings, so the distance is weakly determined "
         "(`stddev['distance']`, σ²(JᵀJ)⁻¹); it is exactly unidentifiable only when every wearing has the eye at "
         "the same place (tests/calib/test_display.py). The re-calibration's predictions barely depend on it.\n"),
        ("Time", f"Screen fit on {n_sessions - 1} sessions × 2 eyes × 20 alignments: {t_screen:.2f} s (median, warm); "
                 f"a re-calibration: {t_recal:.3f} s; the whole run {elapsed:.0f} s.\n"),
    ]
    write_markdown(d, "Experiment 8 — head-mounted display calibration from alignments",
                   header(__file__, argv), sections)

    save_rows(d, rows, screen_rows, loo_rows)
    figures(d, rows, loo_rows, n_units)
    progress(f"wrote {d}/results.md ({elapsed:.0f} s)")


def save_rows(d, rows, screen_rows, loo_rows):
    """Every measured row, gzipped JSON (the figures can be redrawn from it: ``--replot``)."""
    import gzip
    import json

    with gzip.open(d / "rows.json.gz", "wt") as f:
        json.dump(dict(part_a=rows, screens=screen_rows, loo=loo_rows), f, default=float)


def figures(d, rows, loo_rows, n_units):
    """prediction.png, eye_ipd.png and loo.png from the measured rows."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator, ScalarFormatter

    med_obs, med_true, med_eye = medians(rows, "held_obs"), medians(rows, "held_true"), medians(rows, "eye_mm")
    med_ipd = medians([r for r in rows if r["eye"] == "left"], "ipd_mm")
    by = {}
    for r in loo_rows:
        by.setdefault((r["headset"], r["session"], r["eye"]), {})[r["method"]] = r["loo_rms"]

    def plain(ax, ks_x=False):
        """Plain numbers at 1-2-3-5 steps on both log axes (x: the numbers of alignments when ``ks_x``)."""
        for axis, lim in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
            ticks = [m * 10.0 ** e for e in range(-2, 5) for m in (1, 2, 3, 5) if lim[0] <= m * 10.0 ** e <= lim[1]]
            if axis is ax.xaxis and ks_x:
                ticks = list(KS)
            axis.set_major_locator(FixedLocator(ticks))
            axis.set_major_formatter(ScalarFormatter())
            axis.set_minor_locator(NullLocator())
            axis.set_minor_formatter(NullFormatter())

    styles = {"DLT (SPAAM)": ("C3", "s-"), "DLT refined": ("C1", "d--"), "frustum": ("C2", "^-"),
              "screen (re-cal.)": ("C0", "o-"), "screen (re-cal., no prior)": ("C4", "v--"),
              "screen (re-cal., huber)": ("C0", "o:")}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for ax, med, title in ((axes[0], med_obs, "against the observed held-out alignments"),
                           (axes[1], med_true, "against their noise-free pixels")):
        for m in METHODS:
            ks = [k for k in KS if (m, k) in med]
            ax.plot(ks, [med[(m, k)] for k in ks], styles[m][1], color=styles[m][0], label=m)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("alignments used per eye")
        ax.set_ylabel("held-out RMS error (px, median over eyes)")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        plain(ax, True)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Prediction of 20 held-out alignments ({n_units} eyes)", fontsize=11)
    fig.savefig(d / "prediction.png", dpi=90)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for ax, med, lab in ((axes[0], med_eye, "eye centre error (mm, median)"), (axes[1], med_ipd, "IPD error (mm, median)")):
        for m in METHODS:
            ks = [k for k in KS if (m, k) in med]
            ax.plot(ks, [med[(m, k)] for k in ks], styles[m][1], color=styles[m][0], label=m)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("alignments used per eye")
        ax.set_ylabel(lab)
        ax.grid(True, which="both", alpha=0.3)
        plain(ax, True)
    axes[0].legend(fontsize=8)
    fig.suptitle("Eye centre and IPD against the truth", fontsize=11)
    fig.savefig(d / "eye_ipd.png", dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 5), constrained_layout=True)
    x = np.array([v["DLT (SPAAM)"] for v in by.values()])
    ys = []
    for m, c, mk in (("frustum", "C2", "^"), ("DLT refined", "C1", "d"), ("frustum (huber)", "C0", "o")):
        y = np.array([v[m] for v in by.values()])
        ys.append(y)
        ax.scatter(x, y, s=16, color=c, marker=mk, label=m, alpha=0.75)
    allv = np.concatenate([x] + ys)
    allv = allv[np.isfinite(allv)]
    lim = [allv.min() * 0.9, allv.max() * 1.1]
    ax.plot(lim, lim, "k-", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("SPAAM DLT: leave-one-out RMS (px)")
    ax.set_ylabel("geometric model: leave-one-out RMS (px)")
    ax.set_title("Leave-one-out per eye and session (below the line: better)", fontsize=10)
    ax.set_xlim(lim)
    ax.set_ylim(lim)
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    plain(ax)
    ax.set_xlim(lim)
    ax.set_ylim(lim)
    fig.savefig(d / "loo.png", dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main(sys.argv[1:])
