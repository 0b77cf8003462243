"""The fitted model: parameter layout (names), and residuals in pixels.

The parameter vector θ is flat and every entry has a name:

- ``rig_pose[k].position.{x,y,z}`` — the cyclopean eye e (stereo "ipd"), or
  the left eye (stereo "free"; the cyclopean eye is reported as the midpoint),
  or the eye (mono), in world coordinates;
- ``rig_pose[k].rotation.{x,y,z}`` — a tangent-space increment δ of the
  orientation: R_world_eye = R_ref · Exp(δ), with R_ref a stored unit
  quaternion. Orientations are never fitted as yaw/pitch/roll or raw
  quaternion coordinates;
- ``ipd`` — the interpupillary distance t (3.50, 3.52);
- ``stereo.translation.{x,y,z}``, ``stereo.rotation.{x,y,z}`` — the free
  right-from-left eye transform (seed eye axes);
- ``frustum.<g>.{tan_left,tan_right,tan_down,tan_up}`` — l/|n|, r/|n|, b/|n|,
  t/|n|: what the image can tell (the tangents of OpenXR's angles);
  ``frustum.<g>.{near,far}`` — n and f, fitted only from observed depth;
- ``distortion.<eye>.{k1,…,k6,p1,p2}`` — OpenCV's coefficients.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..camera._eye import eye_transform
from ._problem import DIST_NAMES, EYE_NAMES, FitModel, FitStructure
from ..geometry._quaternion import quat_exp, quat_multiply, quat_to_matrix
from ..geometry._rigid import rigid_transform, transform_points
from ..camera._stereo import stereo_offset

ALIASES_SCALAR = ("near", "far", "ipd") + DIST_NAMES
N_DIST = {"none": 0, "radtan5": 5, "rational8": 8}


@dataclasses.dataclass(frozen=True)
class Layout:
    """Names and index blocks of θ for one (structure, model) pair."""

    names: tuple[str, ...]
    free: tuple[bool, ...]
    pose_pos: tuple          # (P, 3) indices
    pose_rot: tuple          # (P, 3)
    ipd: int | None
    rel_pos: tuple | None    # (3,)
    rel_rot: tuple | None
    frustum: tuple           # (G, 6) indices: tan_left, tan_right, tan_down, tan_up, near, far
    dist: tuple | None       # (E, 8) indices or None
    eye_group: tuple         # eye code (0 left, 1 right, 2 mono) -> frustum group
    eye_dist: tuple          # eye code -> distortion row
    group_names: tuple
    dist_eyes: tuple
    stereo: str

    @property
    def size(self) -> int:
        return len(self.names)

    @property
    def free_index(self) -> np.ndarray:
        return np.nonzero(np.array(self.free))[0]

    def index(self, name: str) -> int:
        return self.names.index(name)


def effective_stereo(structure: FitStructure, model: FitModel) -> str:
    if structure.eyes_present == (2,):
        return "mono"
    if model.stereo == "mono":
        raise ValueError("argument `model.stereo` is 'mono' but the observations name left/right eyes.")
    return model.stereo


def build_layout(structure: FitStructure, model: FitModel) -> Layout:
    stereo = effective_stereo(structure, model)
    names: list[str] = []

    def add(*ns):
        start = len(names)
        names.extend(ns)
        return tuple(range(start, len(names)))

    pose_pos, pose_rot = [], []
    for k in range(structure.n_poses):
        pose_pos.append(add(*(f"rig_pose[{k}].position.{c}" for c in "xyz")))
        pose_rot.append(add(*(f"rig_pose[{k}].rotation.{c}" for c in "xyz")))
    ipd = add("ipd")[0] if stereo == "ipd" else None
    rel_pos = add(*(f"stereo.translation.{c}" for c in "xyz")) if stereo == "free" else None
    rel_rot = add(*(f"stereo.rotation.{c}" for c in "xyz")) if stereo == "free" else None
    eyes = (2,) if stereo == "mono" else (0, 1)
    if model.frustum == "shared" or stereo == "mono":
        group_names = ("mono",) if stereo == "mono" else ("shared",)
        eye_group = (0, 0, 0)
    else:
        group_names = ("left", "right")
        eye_group = (0, 1, 0)
    frustum = [add(*(f"frustum.{g}.{p}" for p in ("tan_left", "tan_right", "tan_down", "tan_up", "near", "far")))
               for g in group_names]
    dist, dist_eyes = None, ()
    if model.distortion != "none":
        dist_eyes = tuple(EYE_NAMES[e] for e in eyes)
        dist = tuple(add(*(f"distortion.{e}.{c}" for c in DIST_NAMES)) for e in dist_eyes)
    eye_dist = (0, 1, 0) if len(dist_eyes) == 2 else (0, 0, 0)

    free = np.ones(len(names), bool)
    fixed = model.fixed_dict
    for g in frustum:
        if not structure.has_depth:
            free[g[4]] = free[g[5]] = False
    if dist is not None:
        nd = N_DIST[model.distortion]
        for row in dist:
            for j in range(8):
                if j >= nd:  # DIST_NAMES is OpenCV's order: the first nd are the model's
                    free[row[j]] = False
    for key in fixed:
        hit = _match(names, key)
        if not hit:
            raise ValueError(f"field `fixed.{key}` names no parameter of this model.")
        for i in hit:
            free[i] = False
    for key in model.initial_dict:
        if not _match(names, key):
            raise ValueError(f"field `initial.{key}` names no parameter of this model.")
    return Layout(tuple(names), tuple(bool(f) for f in free), tuple(pose_pos), tuple(pose_rot), ipd, rel_pos,
                  rel_rot, tuple(frustum), dist, eye_group, eye_dist, group_names, dist_eyes, stereo)


def _match(names, key: str) -> list[int]:
    """Indices named by ``key``: an exact name, a prefix block (``rig_pose[0]``), or a scalar alias."""
    if key in names:
        return [names.index(key)]
    if key in ALIASES_SCALAR:
        return [i for i, n in enumerate(names) if n.split(".")[-1] == key]
    return [i for i, n in enumerate(names) if n.startswith(key + ".")]


def expand_values(names, spec: dict, field: str) -> dict[int, float]:
    """Turn a ``fixed``/``initial`` dict into index → value (vectors allowed for blocks)."""
    out = {}
    for key, val in spec.items():
        idx = _match(names, key)
        vals = np.atleast_1d(np.asarray(val, dtype=np.float64))
        if vals.size == 1:
            vals = np.repeat(vals, len(idx))
        if vals.size != len(idx):
            raise ValueError(f"field `{field}.{key}` must hold {len(idx)} values, got {vals.size}.")
        if not np.all(np.isfinite(vals)):
            raise ValueError(f"field `{field}.{key}` must be finite.")
        out.update(dict(zip(idx, vals.tolist())))
    return out


def rig_transforms(theta, qref, layout: Layout):
    """T_eye_world of each rig pose (P, 4, 4) and the eye → image transforms.

    Returns ``(T_rig, E_eye)`` where ``E_eye[e]`` (for e = left, right, mono)
    maps the rig eye frame to that eye: stereo_offset for "ipd", T_right_left for
    the right eye in "free" mode, identity otherwise.
    """
    pos = theta[np.array(layout.pose_pos)]
    rot = theta[np.array(layout.pose_rot)]
    q = quat_multiply(qref[:-1], quat_exp(rot))
    T_rig = eye_transform(pos, quat_to_matrix(q))
    eye4 = jnp.eye(4, dtype=theta.dtype)
    if layout.stereo == "ipd":
        t = theta[layout.ipd]
        E = jnp.stack([stereo_offset(t, "left"), stereo_offset(t, "right"), eye4])
    elif layout.stereo == "free":
        qr = quat_multiply(qref[-1], quat_exp(theta[np.array(layout.rel_rot)]))
        T_rel = rigid_transform(quat_to_matrix(qr), theta[np.array(layout.rel_pos)])
        E = jnp.stack([eye4, T_rel, eye4])
    else:
        E = jnp.stack([eye4, eye4, eye4])
    return T_rig, E


def image_transforms(theta, qref, layout: Layout, structure: FitStructure):
    """World → eye transform of every image, (I, 4, 4)."""
    T_rig, E = rig_transforms(theta, qref, layout)
    return E[np.array(structure.image_eye)] @ T_rig[np.array(structure.image_pose)]


def _distort(a, b, coeffs):
    """OpenCV's distortion on normalised OpenCV coordinates (x, y) = (a, −b) in seed axes."""
    from ..camera._distortion import distort_normalized

    xy = distort_normalized(jnp.stack([a, -b], -1), coeffs)
    return xy[..., 0], -xy[..., 1]


def predict(theta, qref, points, layout: Layout, structure: FitStructure):
    """Predicted OpenCV pixels (M, 2), NDC z (M,) and eye depth −z (M,) of every observation."""
    W, H = structure.image_size
    E_img = image_transforms(theta, qref, layout, structure)
    obs_img = np.array(structure.obs_image)
    p = transform_points(E_img[obs_img], points[np.array(structure.obs_point)])
    z = p[:, 2]
    tiny = jnp.asarray(1e-12, theta.dtype)
    zs = jnp.where(z < -tiny, z, -tiny)
    a, b = p[:, 0] / -zs, p[:, 1] / -zs
    eyes = np.array(structure.image_eye)[obs_img]
    if layout.dist is not None:
        D = theta[np.array(layout.dist)][np.array(layout.eye_dist)[eyes]]
        a, b = _distort(a, b, D)
    F = theta[np.array(layout.frustum)][np.array(layout.eye_group)[eyes]]
    tl, tr, td, tu, n, f = (F[:, i] for i in range(6))
    x_ndc = (2 * a - (tr + tl)) / (tr - tl)
    y_ndc = (2 * b - (tu + td)) / (tu - td)
    u = (W / 2) * x_ndc + (W - 1) / 2
    v = (H - 1) - ((H / 2) * y_ndc + (H - 1) / 2)
    ndc_z = (2 / (n - f)) * (n + f - f * n / zs) - (n + f) / (n - f)
    return jnp.stack([u, v], -1), ndc_z, -z


def robust_factor(sq, loss: str, c: float):
    """sqrt(ρ(s)/s) for s = ‖r‖²: scaling a residual by it makes ‖r̃‖² = ρ(‖r‖²) exactly."""
    if loss == "l2":
        return jnp.ones_like(sq)
    c2 = c * c
    small = sq < 1e-30
    s = jnp.where(small, jnp.ones_like(sq), sq)
    if loss == "huber":
        rho = jnp.where(s <= c2, s, 2 * c * jnp.sqrt(s) - c2)
    else:  # cauchy
        rho = c2 * jnp.log1p(s / c2)
    return jnp.where(small, jnp.ones_like(sq), jnp.sqrt(rho / s))


def residuals(theta, qref, points, pixels, depth, depth_mask, layout: Layout, structure: FitStructure,
              model: FitModel, robust: bool = True):
    """Flat residual vector: (u, v) pixel errors per observation, then depth errors (NDC z / depth_sigma)."""
    uv, ndc_z, _ = predict(theta, qref, points, layout, structure)
    r = uv - pixels
    if robust and model.loss != "l2":
        r = r * robust_factor(jnp.sum(r * r, -1), model.loss, model.loss_scale)[:, None]
    out = [r.reshape(-1)]
    if structure.has_depth:
        out.append(jnp.where(depth_mask, (ndc_z - depth) / model.depth_sigma, 0.0))
    return jnp.concatenate(out)
