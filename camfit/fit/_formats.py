"""PROBLEM.json in: the dict a user writes (docs/formats.md) → ``FitProblem`` and ``FitModel``.

RESULT.json out is ``result_to_dict`` (``_result.py``).
"""

from __future__ import annotations

import numpy as np

from .. import _json_fields as J
from ._problem import FitModel, make_problem


def problem_from_dict(doc: dict):
    """PROBLEM.json (a parsed dict) → (FitProblem, FitModel); ValueError naming the field on bad input."""
    size = J.image_size(J.require(doc, "image_size", "image_size"))
    points = J.vectors(J.require(doc, "points", "points"), 3, "points")
    obs = J.require(doc, "observations", "observations")
    if not isinstance(obs, list) or not obs:
        raise ValueError("field `observations` must be a non-empty list of images.")
    for i, ob in enumerate(obs):
        if not isinstance(ob, dict):
            raise ValueError(f"field `observations[{i}]` must be an object.")
        J.require(ob, "eye", f"observations[{i}].eye")
        J.require(ob, "point_index", f"observations[{i}].point_index")
        px = J.require(ob, "pixels", f"observations[{i}].pixels")
        J.vectors(px, 2, f"observations[{i}].pixels")
        idx = ob["point_index"]
        if not isinstance(idx, list) or any(isinstance(v, bool) or not isinstance(v, int) for v in idx):
            raise ValueError(f"field `observations[{i}].point_index` must be a list of integers.")
        if len(idx) != len(px):
            raise ValueError(f"fields `observations[{i}].point_index` and `.pixels` have different lengths "
                             f"({len(idx)} and {len(px)}).")
    m = doc.get("model", {}) or {}
    if not isinstance(m, dict):
        raise ValueError("field `model` must be an object.")
    stereo = J.choice(m.get("stereo", "ipd"), ("ipd", "free", "mono"), "model.stereo")
    frustum = J.choice(m.get("frustum", "shared"), ("shared", "per_eye"), "model.frustum")
    distortion = J.choice(m.get("distortion", "none"), ("none", "radtan5", "rational8"), "model.distortion")
    loss = J.choice(m.get("loss", "l2"), ("l2", "huber", "cauchy"), "model.loss")
    scale = J.number(m.get("loss_scale", 1.0), "model.loss_scale")
    if m.get("skew", 0) not in (0, False):
        raise ValueError("field `model.skew` must be 0: camfit's frustum has zero skew.")
    fixed = doc.get("fixed", {}) or {}
    initial = doc.get("initial", {}) or {}
    for name, d in (("fixed", fixed), ("initial", initial)):
        if not isinstance(d, dict):
            raise ValueError(f"field `{name}` must be an object of parameter name → value.")
    near = J.number(fixed.get("near", -0.1), "fixed.near")
    far = J.number(fixed.get("far", -100.0), "fixed.far")
    conv = J.choice(doc.get("pixel_convention", "opencv"), ("opencv", "seed"), "pixel_convention")
    problem = make_problem(np.array(points), obs, size, pixel_convention=conv)
    model = FitModel(stereo=stereo, frustum=frustum, distortion=distortion, loss=loss, loss_scale=scale,
                     fixed={k: v for k, v in fixed.items()}, initial=dict(initial), near=near, far=far)
    return problem, model


def read_problem(path):
    """Read PROBLEM.json from ``path`` → (FitProblem, FitModel); ValueError naming the file or field."""
    return problem_from_dict(J.load_json(path, "PROBLEM"))
