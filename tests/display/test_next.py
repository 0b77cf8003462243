"""``camfit.display.next_alignment`` (issue 37): its rank update of the fit's covariance against a dense
recomputation from the stacked Jacobian, its prediction against an actual re-fit with the alignment made by the
true eye (data_synth's analytic screen geometry), and its ranking against a brute-force scoring of every
candidate.

One noisy stereo wearing (model "frustum") and three (model "screen"), 12 alignments an eye: the re-fits with
a 13th keep the fits' compiled shapes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import data_synth
from camfit.display import DisplayScreen, calibrate_display, next_alignment
from camfit.display import _next
from camfit.numerics import scaled_covariance

SIZE = (1280, 1024)
NOISE_PX = 0.5      # the wearings' pixel noise: the re-fit's optimum moves by about this, and its covariance with it


@pytest.fixture(scope="module")
def wearings():
    return data_synth.alignment_sessions(7, n_sessions=3, n_alignments=12, noise_px_range=(NOISE_PX, NOISE_PX))


@pytest.fixture(scope="module", params=["frustum", "screen"])
def case(request, wearings):
    sessions = wearings.sessions[:1] if request.param == "frustum" else wearings.sessions
    return request.param, sessions, calibrate_display(sessions, SIZE, model=request.param)


def _fit_jacobian(cal, sessions):
    """The whole fit's pixel Jacobian (m, P), every wearing's alignments through ``Linearized.jacobian``, and each
    row's σ² (its eye's)."""
    rows, s2 = [], []
    for i, s in enumerate(sessions):
        lin = _next.linearize(cal, sessions, session=i)
        X = np.stack([np.asarray(s[e]["points"]) for e in lin.names])
        rows.append(lin.jacobian(X).reshape(-1, lin.cov.shape[0]))
        s2.append(np.repeat(lin.sigma2, 2 * X.shape[1]))
    return np.concatenate(rows), np.concatenate(s2)


def _entries(A, B):
    """max |A − B| over √(Bᵢᵢ Bⱼⱼ): the difference of two covariances in units of B's standard deviations."""
    d = np.sqrt(np.diag(B))
    return float(np.max(np.abs(A - B) / np.outer(d, d)))


def test_rank_update_equals_the_dense_recomputation(case):
    """C' of ``rank_update`` equals (J̃ᵀJ̃ + JₕᵀJₕ/σ²)⁻¹ formed anew from the stacked rows (``scaled_covariance``,
    J̃ the fit's rows over their σ) to 1e-10 for candidates of each eye; and the covariance it starts from is the
    fit's own, (J̃ᵀJ̃)⁻¹ of the fit's Jacobian (the frustum's eyes are separate fits, each with its σ²)."""
    model, sessions, cal = case
    pb = _next._problem(cal, sessions, None, 0, None, None, True)
    J, s2 = _fit_jacobian(cal, sessions)
    Jw = J / np.sqrt(s2)[:, None]
    assert _entries(pb.lin.cov, scaled_covariance(Jw.T @ Jw, 1.0)) < 1e-9
    for k in (0, len(pb.Jc) // 2, len(pb.Jc) - 1):
        Jh = np.asarray(pb.Jc[k])
        dense = scaled_covariance(Jw.T @ Jw + Jh.T @ Jh / pb.sigma2[k], 1.0)
        assert _entries(np.asarray(_next.rank_update(pb.lin.cov, Jh, pb.sigma2[k])), dense) < 1e-10


def test_prediction_equals_the_refit_with_the_alignment_made(case, wearings):
    """The top-ranked alignment, made by the true eye (noise-free) and added: the re-fit's (JᵀJ)⁻¹ at its new
    optimum equals the predicted C'/σ² within 5 % (entries over √(Cᵢᵢ Cⱼⱼ), and each variance), σ² each fit's
    own (a noise-free alignment lowers the fit's σ², not a prediction's business)."""
    model, sessions, cal = case
    best = next_alignment(cal, sessions=sessions, session=0)
    pb = _next._problem(cal, sessions, None, 0, None, None, True)
    name = best.eyes[0]
    k = int(np.argmin(np.abs(pb.candidates - np.r_[best.pixels[0], best.depths[0]]).sum(1)
                      + (np.asarray(pb.lin.names)[pb.eye_of] != name)))
    C_pred = np.asarray(_next.rank_update(pb.lin.cov, pb.Jc[k], pb.sigma2[k])) / pb.sigma2[k]
    truth = wearings.screens[name]
    e_true = wearings.eye_positions[0][name]
    true_eye = DisplayScreen.from_corners(truth["lower_left"], truth["lower_right"], truth["upper_left"], SIZE,
                                          e_true, name).eye_at(e_true)
    X = _next.points_under(true_eye, best.pixels, best.depths)
    grown = [dict(s) for s in sessions]
    a = grown[0][name]
    grown[0][name] = {"points": np.concatenate([a["points"], X]), "pixels": np.concatenate([a["pixels"], best.pixels])}
    lin = _next.linearize(calibrate_display(grown, SIZE, model=model), grown, session=0)
    eye = lin.names.index(name)
    blk = slice(10 * eye, 10 * eye + 10) if model == "frustum" else slice(None)
    C_refit = (lin.cov / lin.sigma2[eye])[blk, blk]
    C_pred, C_now = C_pred[blk, blk], (pb.lin.cov / pb.sigma2[k])[blk, blk]
    assert _entries(C_refit, C_pred) < 0.05
    np.testing.assert_allclose(np.diag(C_refit), np.diag(C_pred), rtol=0.03)
    assert np.all(np.diag(C_pred) <= np.diag(C_now) * (1 + 1e-12))


def test_top_ranked_beats_every_candidate_by_brute_force(case):
    """Every default candidate of both eyes scored anew: C' = ((C)⁻¹ + JₕᵀJₕ/σ²)⁻¹ densely, then the mean over
    the evaluation grid of √λmax(G C' Gᵀ) by numpy: the top-ranked's predicted score is their minimum (1e-9)."""
    model, sessions, cal = case
    pb = _next._problem(cal, sessions, None, 0, None, None, True)
    best = next_alignment(cal, sessions=sessions, session=0)
    Jc, G = np.asarray(pb.Jc), np.asarray(pb.G)
    N = scaled_covariance(pb.lin.cov, 1.0) + np.einsum("kip,kiq->kpq", Jc, Jc) / pb.sigma2[:, None, None]
    d = np.sqrt(np.einsum("kpp->kp", N))
    Ck = np.linalg.inv(N / (d[:, :, None] * d[:, None, :])) / (d[:, :, None] * d[:, None, :])   # all at once
    lam = np.linalg.eigvalsh(np.einsum("kmip,kmjp->kmij", np.einsum("mip,kpq->kmiq", G, Ck), G[None]))[..., -1]
    brute = np.mean(np.sqrt(np.maximum(lam, 0.0)), 1)
    k = int(np.argmin(brute))
    assert best.mean_stddev_px[0] <= brute.min() * (1 + 1e-9)
    assert abs(best.mean_stddev_px[0] - brute[k]) <= 1e-9 * brute[k]
    assert best.eyes[0] == pb.lin.names[pb.eye_of[k]]
    np.testing.assert_allclose(best.pixels[0], pb.candidates[k, :2])
    assert brute.max() > 1.01 * brute.min()       # the candidates differ: the ranking is not a tie


def test_refuses_the_dlt_and_other_sessions(wearings):
    """Model "dlt" is refused by name, and so are sessions that are not the calibration's."""
    s = wearings.sessions[:1]
    cal = calibrate_display(s, SIZE, model="frustum")
    with pytest.raises(ValueError, match="'dlt'.*supports 'frustum' and 'screen'"):
        next_alignment(dataclasses.replace(cal, model="dlt"), sessions=s)
    other = [{e: {"points": v["points"], "pixels": np.asarray(v["pixels"]) + 1.0} for e, v in s[0].items()}]
    with pytest.raises(ValueError, match="not the alignments `calibration` was fitted on"):
        next_alignment(cal, sessions=other)
