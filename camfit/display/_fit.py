"""Head-mounted display calibration from alignments (SPAAM and the chapter's physical screen).

An *alignment* is one tracked 3D point X in the head (tracker) frame, in metres,
and the display pixel the wearer saw it under. A *session* is one wearing: a
dict from eye name ("left", "right" or "mono") to that eye's alignments
``{"points": (N, 3), "pixels": (N, 2)}``. ``calibrate_display`` fits, with no
initial guess:

- ``model="dlt"``: SPAAM (Tuceryan & Navab 2000): a general 3×4 matrix per eye
  and session (11 dof) by the normalised DLT, then refined geometrically (the
  reprojection error; ``refine=False`` keeps the algebraic DLT);
- ``model="frustum"``: the chapter's eye per eye and session: its pose and the
  tangents l/|n|, r/|n|, b/|n|, t/|n| (10 dof, zero skew). The frustum with a
  skew term is the refined "dlt" (exactly that parametrization, 11 dof); on
  the synthetic sessions of experiment 8 (zero skew) it predicts left-out
  alignments worse (experiments/results/exp8_display/results.md), so the skew
  is not needed there;
- ``model="screen"``: one screen per eye name, rigid in the head frame and
  shared by every session (its pose and pixel pitch: 8 dof), and one eye centre
  per eye and session (3 dof). ``screen=`` holds a previous result's screens
  fixed: only the eye centres are fitted (the quick re-calibration after
  putting the headset on again), by default with a Gaussian prior on each
  centre from the wearings the screens were fitted on (``eye_prior``).

The numbers are in ``_model.py``, the per-unit fits in ``_units.py``, the screen's in ``_screen.py``; the least
squares run on camfit's engine (``_solve.py``: ``camfit.numerics.least_squares``), rotations updated in the
tangent space. Robust losses wrap the residuals as the fitter does (``camfit.fit._model.robust_factor``):
‖r̃‖² = ρ(‖r‖²).
"""

from __future__ import annotations

import math

import numpy as np

from ..camera._pixels import check_image_size, check_pixel_convention
from ._alignments import check_duplicates, check_inside, read_sessions
from ._formats import DisplayCalibration, DisplayScreen, screens_from_dict
from ._screen import fit_screen
from ._units import fit_units

MODELS = ("dlt", "frustum", "screen")
LOSSES = ("linear", "huber", "cauchy")


def calibrate_display(sessions, image_size, *, model: str, pixel_convention: str = "opencv", screen=None,
                      loss: str = "linear", loss_scale: float = 5.0, refine: bool = True,
                      eye_prior: bool = True) -> DisplayCalibration:
    """Calibrate a head-mounted display's eyes from alignments; no initial guess (see the module docstring).

    ``image_size`` is the display's (W, H) in pixels; ``pixel_convention`` is
    "opencv" (origin at the centre of the top-left pixel, v down) or "lavalle"
    (the book's (3.49): bottom-left, y up; "seed" is its deprecated name). ``screen`` (model "screen" only): a
    previous model-"screen" result or its ``screens`` (a dict of
    ``DisplayScreen`` or of their JSON objects), held fixed. ``loss``: "linear", "huber" or "cauchy" with
    scale ``loss_scale`` px. ``refine`` (model "dlt"): False keeps SPAAM's
    algebraic DLT without the geometric refinement. ``eye_prior`` (with
    ``screen``): each new eye centre gets the Gaussian prior of the wearings the
    screen was fitted on (``DisplayScreen.eye_mean``/``eye_spread``, weighed by
    its ``pixel_sigma``); False fits the alignments alone.
    """
    W, H = check_image_size(image_size)
    size = (W, H)
    pixel_convention = check_pixel_convention(pixel_convention)
    _check_options(model, loss, loss_scale, screen)
    units = read_sessions(sessions, H, pixel_convention)
    check_inside(units, size)
    check_duplicates(units, len(sessions))
    if model == "screen":
        fit = fit_screen(units, size, pixel_convention, _given_screens(screen, size), loss, float(loss_scale),
                         eye_prior)
    else:
        fit = fit_units(units, size, pixel_convention, model, loss, float(loss_scale), refine)
    sess = [dict() for _ in range(len(sessions))]
    for u, e in zip(units, fit.eyes):
        sess[u.session][u.eye] = e
    ipd, ipd_sd = _ipds(sess, units, fit.position_cov)
    warnings = fit.warnings + [f"{u.name}: the solver stopped without converging."
                               for u, e in zip(units, fit.eyes) if not e.converged]
    return DisplayCalibration(model, size, pixel_convention, loss, float(loss_scale), sess, ipd, ipd_sd,
                              fit.screens, screen is not None, fit.rank, fit.n_free, fit.unidentifiable,
                              fit.null_combinations, warnings)


def _check_options(model, loss, loss_scale, screen) -> None:
    if model not in MODELS:
        raise ValueError(f"argument `model` must be one of {', '.join(map(repr, MODELS))}, got {model!r}.")
    if loss not in LOSSES:
        raise ValueError(f"argument `loss` must be one of {', '.join(map(repr, LOSSES))}, got {loss!r}.")
    if not (isinstance(loss_scale, (int, float)) and loss_scale > 0 and math.isfinite(loss_scale)):
        raise ValueError(f"argument `loss_scale` must be a positive number of pixels, got {loss_scale!r}.")
    if screen is not None and model != "screen":
        raise ValueError(f"argument `screen` is for model 'screen' only, got model {model!r}.")


def _given_screens(screen, size) -> dict | None:
    """The ``DisplayScreen`` per eye name of ``screen=`` (a result, its screens or their JSON), or None."""
    if screen is None:
        return None
    if isinstance(screen, DisplayCalibration):
        if screen.screens is None:
            raise ValueError("argument `screen` is a result of model "
                             f"{screen.model!r}, which has no screens (use a model 'screen' result).")
        screen = screen.screens
    screens = screen if all(isinstance(v, DisplayScreen) for v in getattr(screen, "values", lambda: [])()) \
        else screens_from_dict(screen, "screen")
    for eye, s in screens.items():
        if tuple(s.image_size) != size:
            raise ValueError(f"argument `screen['{eye}']` is for a {s.image_size[0]}×{s.image_size[1]} "
                             f"display, but `image_size` is {size[0]}×{size[1]}.")
    return screens


def _ipds(sess, units, position_cov):
    """Per session, the distance between the left and right eye centres and its standard deviation (None
    without both eyes)."""
    ipd, ipd_sd = [], []
    for i, s in enumerate(sess):
        if "left" not in s or "right" not in s:
            ipd.append(None)
            ipd_sd.append(None)
            continue
        d = s["left"].eye_position - s["right"].eye_position
        t = float(np.linalg.norm(d))
        g = np.concatenate([d, -d]) / t
        li = next(k for k, u in enumerate(units) if u.session == i and u.eye == "left")
        ri = next(k for k, u in enumerate(units) if u.session == i and u.eye == "right")
        C = position_cov(li, ri)
        ipd.append(t)
        ipd_sd.append(None if C is None else float(np.sqrt(max(g @ C @ g, 0.0))))
    return ipd, ipd_sd
