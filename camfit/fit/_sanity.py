"""What ``fit`` checks before it works, and after: its arguments by name, and whether a solver's "converged"
describes a camera that could have taken the pictures.

A least-squares fit can stop at a stationary point that no camera reaches: points behind the eye that sees
them, a focal length collapsed towards 0 (a field of view near 180°, where every pixel lies on one line of
sight), or residuals as large as the pixels' own spread (random pixels). Such a fit is never reported as
converged (``plausibility``); the reason says what is wrong. A held parameter at the edge of its range (an IPD held at 0 on images from both eyes) is not wrong but is worth a
warning (``boundary_warnings``): the fit is then as good as the constraint allows, however poor.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._problem import FitModel, FitProblem, observations_in_use, structure_arrays
from ._result import FitResult, observations_unseen

COLLAPSED_FOV_DEG = 175.0
"""A fitted field of view (per axis) at or above this is a collapsed focal length: a pinhole's fx = W/(r − l)
is then below 2.2 % of the image width; no rectilinear lens comes near it."""


UNEXPLAINED = 0.5
"""``unexplained_share`` at or above this is a fit that explains little: uniformly random pixels give 0.9–1.7, a
sound fit 0.002–0.004, and an L2 fit to data with 30 % outliers 0.33."""


def check_fit_arguments(problem, model, dtype) -> None:
    """Refuse a ``problem`` that is no ``FitProblem``, a ``model`` that is no ``FitModel`` and a ``dtype`` that is
    not a floating type, by name, before any tracing."""
    if not isinstance(problem, FitProblem):
        raise ValueError(f"argument `problem` must be a FitProblem (from camfit.make_problem or read_problem), "
                         f"got {type(problem).__name__}.")
    if model is not None and not isinstance(model, FitModel):
        raise ValueError(f"argument `model` must be a FitModel or None, got {type(model).__name__}.")
    if dtype is not None:
        try:
            dt = np.dtype(dtype)
        except TypeError:
            raise ValueError(f"argument `dtype` must be a floating dtype (float32 or float64), got {dtype!r}.") from None
        if dt.kind != "f":
            raise ValueError(f"argument `dtype` must be a floating dtype (float32 or float64), got {dt.name}.")


def plausibility(res: FitResult, problem: FitProblem) -> list[str]:
    """What makes a fitted model unable to have taken the pictures, one phrase each (empty when plausible):
    observed points (of weight > 0) behind their eye, a collapsed focal length (``COLLAPSED_FOV_DEG``), residuals
    as large as the pixels' own spread (``UNEXPLAINED``)."""
    out = []
    used = observations_in_use(res.structure, problem.weights)
    unseen = res.unseen
    if unseen is None:   # a FitResult assembled by hand
        unseen = observations_unseen(res.structure, problem.points, res.model, res.layout, res.theta, res.T_rig,
                                     res.E_offsets)
    behind = int(np.sum(unseen[used]))
    if behind:
        out.append(f"{behind} of {int(used.sum())} observed points lie behind their eye")
    W, H = res.structure.image_size
    free = np.array(res.layout.free)
    for g, row in zip(res.layout.group_names, res.layout.frustum):
        if not np.any(free[list(row[:4])]):
            continue      # the tangents were given: the user's camera, not the fit's
        tl, tr, td, tu = (float(res.theta[i]) for i in row[:4])
        bad = [f"{axis} {size / (hi - lo):.3g} px ({np.degrees(np.arctan(hi) - np.arctan(lo)):.4g}°)"
               for axis, lo, hi, size in (("fx", tl, tr, W), ("fy", td, tu, H))
               if hi > lo and np.degrees(np.arctan(hi) - np.arctan(lo)) >= COLLAPSED_FOV_DEG]
        if bad:
            out.append(f"frustum.{g}: the focal length collapsed, {' and '.join(bad)} field of view")
    ratio = unexplained_share(res, problem)
    if ratio >= UNEXPLAINED:
        out.append(f"the median residual is {ratio:.2g} of the pixels' own median spread about their image's "
                   "mean (the model explains little of them)")
    return out


def unexplained_share(res: FitResult, problem: FitProblem) -> float:
    """Median residual length over the median distance of each image's pixels from that image's mean pixel
    (observations of weight > 0): about 1 for a model that explains nothing, ~1e-3 for a sound fit."""
    used = observations_in_use(res.structure, problem.weights)
    image = structure_arrays(res.structure)[3][used]
    px = np.asarray(problem.pixels, np.float64)[used]
    if not len(px):
        return float("nan")
    # One pass over the observations (per-image sums by bincount): this runs after every fit.
    count = np.bincount(image)
    mean = np.stack([np.bincount(image, px[:, k], minlength=len(count)) for k in (0, 1)], -1) / \
        np.maximum(count, 1)[:, None]
    spread = np.linalg.norm(px - mean[image], axis=1)
    with np.errstate(all="ignore"):
        r = np.nanmedian(np.linalg.norm(np.asarray(res.residuals_px, np.float64)[used], axis=1))
        return float(r / np.median(spread))


def boundary_warnings(res: FitResult, model: FitModel) -> list[str]:
    """Warnings for held parameters at the edge of their range: an IPD held at 0 with images from both eyes."""
    ipd = model.fixed_dict.get("ipd")
    eyes = set(res.structure.eyes_present)
    if ipd is not None and float(ipd) == 0.0 and {0, 1} <= eyes:
        return [f"the IPD is held at 0 on images from both eyes, so both eyes sit at one point (RMS "
                f"{res.rms_px:.3g} px): free `ipd` or hold it at the measured distance if the RMS is above the "
                "pixel noise."]
    return []


def checked_result(res: FitResult, problem: FitProblem, model: FitModel) -> FitResult:
    """``res`` reported not converged (no standard deviations) where ``plausibility`` finds something, with the
    reason and a warning; ``boundary_warnings`` added."""
    warnings = list(res.warnings) + boundary_warnings(res, model)
    why = plausibility(res, problem)
    if not why:
        return dataclasses.replace(res, warnings=warnings)
    warnings.append(f"the fitted model cannot have taken these pictures ({'; '.join(why)}); it is reported as "
                    "not converged.")
    if not res.converged:     # its reason (the solver's, or ``invalid_parameters``') stands: ``fit``'s restarts read it
        return dataclasses.replace(res, warnings=warnings)
    warnings.append("standard deviations are not given: they mean nothing where the fit did not converge.")
    return dataclasses.replace(res, converged=False, reason="invalid result: " + "; ".join(why), warnings=warnings,
                               stddev={k: None for k in res.stddev})


def check_step_count(value, name: str = "max_steps") -> int:
    """``value`` as an int of at least 1 (an iteration bound), else a ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer, float, np.floating)) or \
            not np.isfinite(float(value)) or int(value) != value or int(value) < 1:
        raise ValueError(f"argument `{name}` must be an integer of at least 1, got {value!r}.")
    return int(value)


def check_tolerance(value, name: str = "tol") -> float | None:
    """``value`` (None: the default) as a finite float ≥ 0, else a ValueError naming ``name``: a NaN tolerance
    is never met, so the loop would run to its bound and report it as not converged."""
    if value is None:
        return None
    try:
        tol = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"argument `{name}` must be a finite number ≥ 0, got {value!r}.") from None
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"argument `{name}` must be a finite number ≥ 0, got {value!r}.")
    return tol
