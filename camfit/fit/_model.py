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
- ``distortion.<eye>.{k1,…,k6,p1,p2}`` — OpenCV's coefficients; for a wide lens (``WIDE_LENSES``) its
  own terms instead (``lens_slots``: fisheye k1–k4, omnidir xi k1 k2 p1 p2, eucm alpha beta, double
  sphere xi alpha), which replace the perspective divide.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..camera._distortion import OPENCV_DIST_FIELDS, distort_normalized
from ..camera._eye import eye_transform
from ..camera._models import SKEW, camera_model
from ..camera._pixels import flip_axes, flip_rows
from ._problem import DIST_NAMES, EYE_NAMES, WIDE_LENSES, FitModel, FitStructure
from ..geometry._quaternion import quat_exp, quat_multiply, quat_to_matrix
from ..geometry._rigid import rigid_transform
from ..geometry._rotvec import rotvec_right_jacobian
from ..camera._stereo import stereo_offset
from ..numerics import robust_factor   # the robust losses' one home (numerics/_robust.py)

ALIASES_SCALAR = ("near", "far", "ipd") + OPENCV_DIST_FIELDS + ("xi", "alpha", "beta")


def lens_slots(lens: str) -> tuple:
    """A wide lens' terms in θ: its ``CAMERA_MODELS`` fields after fx fy cx cy, its skew (``SKEW``) left out: the
    chapter's frustum has none."""
    return tuple(f for f in camera_model(lens).fields[4:] if f != SKEW.get(lens))


N_DIST = {"none": 0, "radtan5": 5, "rational8": 8, "thin_prism": 12, "tilted": 14,
          **{lens: len(lens_slots(lens)) for lens in WIDE_LENSES}}


def dist_slots(distortion: str) -> tuple:
    """The distortion coefficients a model's θ carries per eye: for OpenCV's pinhole models 8 in OpenCV's order
    (``DIST_NAMES``), or all 14 for the thin prism and tilted models, those beyond the model's own ``N_DIST``
    held at 0; for a wide lens its ``lens_slots``."""
    if distortion in WIDE_LENSES:
        return lens_slots(distortion)
    return OPENCV_DIST_FIELDS if N_DIST[distortion] > len(DIST_NAMES) else DIST_NAMES


def lens_start(distortion: str) -> dict:
    """The start of a wide lens' terms: a lens that near the axis is the perspective camera the linear start fits,
    with the same tangents. Fisheye: the first terms of tan θ's series, θ_d = θ (1 + θ²/3 + 2θ⁴/15 + 17θ⁶/315 +
    62θ⁸/2835); omnidir: ξ = 0, the pinhole; EUCM and the double sphere: α = 1/2 (β = 1, ξ = 0), the unified
    lens valid out to 180° off the axis (``calib._wide_rows.START_SHAPE``'s)."""
    if distortion not in WIDE_LENSES:
        return {}
    if distortion == "fisheye":
        return dict(zip(lens_slots("fisheye"), (1 / 3, 2 / 15, 17 / 315, 62 / 2835)))
    if distortion == "omnidir":
        return dict.fromkeys(lens_slots("omnidir"), 0.0)
    return {"eucm": dict(alpha=0.5, beta=1.0), "double_sphere": dict(xi=0.0, alpha=0.5)}[distortion]


def lens_project(lens: str, terms, p_eye):
    """Normalised seed coordinates (a, b) of eye-frame points (…, 3) through the wide lens ``lens`` with its
    ``lens_slots`` terms (…, n), and its valid mask: the model's own projection with fx = fy = 1, cx = cy = 0 and
    no skew, in OpenCV's axes (the flip F there and back)."""
    model, slots = camera_model(lens), lens_slots(lens)
    shape = jnp.broadcast_shapes(terms.shape[:-1], p_eye.shape[:-1])
    cols = [terms[..., slots.index(f)] if f in slots else jnp.full((), d, terms.dtype)
            for f, d in zip(model.fields, model.defaults)]
    params = jnp.stack([jnp.broadcast_to(c, shape) for c in cols], -1)
    xy, valid = model.project(params, flip_axes(p_eye))
    return xy[..., 0], -xy[..., 1], valid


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
    dist: tuple | None       # (E, 8 or 14) indices (``dist_slots``) or None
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


@functools.lru_cache(maxsize=64)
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
        dist = tuple(add(*(f"distortion.{e}.{c}" for c in dist_slots(model.distortion))) for e in dist_eyes)
    eye_dist = (0, 1, 0) if len(dist_eyes) == 2 else (0, 0, 0)

    free = np.ones(len(names), bool)
    fixed = model.fixed_dict
    for g in frustum:
        if not structure.has_depth:
            free[g[4]] = free[g[5]] = False
    if dist is not None:
        nd = N_DIST[model.distortion]
        for row in dist:
            for j in range(len(row)):
                if j >= nd:  # the slots are OpenCV's order: the first nd are the model's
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


@functools.lru_cache(maxsize=64)
def pose_columns(layout: Layout) -> np.ndarray:
    """(P, 6) θ indices of each rig pose block: position x, y, z, then the rotation increment δ (read-only)."""
    out = np.concatenate([np.array(layout.pose_pos, int).reshape(-1, 3),
                          np.array(layout.pose_rot, int).reshape(-1, 3)], 1)
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=64)
def global_columns(layout: Layout) -> np.ndarray:
    """θ indices of the shared block (IPD or stereo relation, frustum groups, distortion), in θ's order
    (read-only)."""
    in_pose = set(pose_columns(layout).reshape(-1).tolist())
    out = np.array([i for i in range(layout.size) if i not in in_pose], int)
    out.flags.writeable = False
    return out


@dataclasses.dataclass(frozen=True)
class ObsLayout:
    """Where each shared quantity sits in the shared block ``glob = θ[global_columns]`` (static)."""

    stereo: str
    ipd: int | None
    rel_pos: tuple | None
    rel_rot: tuple | None
    frustum: tuple          # (G_f, 6)
    dist: tuple | None      # (E, 8 or 14)
    eye_group: tuple
    eye_dist: tuple
    image_size: tuple
    has_depth: bool
    loss: str
    loss_scale: float
    depth_sigma: float
    n_dist: int = 0
    lens: str = ""          # a wide lens of ``WIDE_LENSES``, or "" for the perspective divide


@functools.lru_cache(maxsize=64)
def obs_layout(layout: Layout, structure: FitStructure, model: FitModel) -> ObsLayout:
    pos = {int(c): j for j, c in enumerate(global_columns(layout))}
    loc = lambda idx: None if idx is None else tuple(pos[int(i)] for i in idx)  # noqa: E731
    return ObsLayout(layout.stereo, None if layout.ipd is None else pos[layout.ipd], loc(layout.rel_pos),
                     loc(layout.rel_rot), tuple(loc(r) for r in layout.frustum),
                     None if layout.dist is None else tuple(loc(r) for r in layout.dist), layout.eye_group,
                     layout.eye_dist, tuple(structure.image_size), bool(structure.has_depth), model.loss,
                     float(model.loss_scale), float(model.depth_sigma), N_DIST[model.distortion],
                     model.distortion if model.distortion in WIDE_LENSES else "")


def _eye_offsets(x, q_rel, stereo: str, ipd, rel_pos, rel_rot):
    """(3, 4, 4): the rig eye → left, right, mono eye transforms (stereo_offset for "ipd", T_right_left for
    the right eye in "free" mode, identity otherwise); ``ipd``/``rel_*`` index ``x``."""
    eye4 = jnp.eye(4, dtype=x.dtype)
    if stereo == "ipd":
        t = x[ipd]
        return jnp.stack([stereo_offset(t, "left"), stereo_offset(t, "right"), eye4])
    if stereo == "free":
        qr = quat_multiply(q_rel, quat_exp(x[np.array(rel_rot)]))
        T_rel = rigid_transform(quat_to_matrix(qr), x[np.array(rel_pos)])
        return jnp.stack([eye4, T_rel, eye4])
    return jnp.stack([eye4, eye4, eye4])


def obs_eye_transforms(pose6, glob, q_pose, q_rel, ol: ObsLayout):
    """(3, 3, 4): world → left, right and mono eye (top three rows) of one rig pose (position, rotation
    increment δ about ``q_pose``): the chain's T_eye (3.36) and the stereo offsets (3.50–3.52)."""
    offsets = _eye_offsets(glob, q_rel, ol.stereo, ol.ipd, ol.rel_pos, ol.rel_rot)
    return (offsets @ _rig_transform(pose6, q_pose))[:, :3, :]


def _rig_transform(pose6, q_pose):
    """T_eye (3.36) of rig poses (…, 6): the position and the rotation R_world_eye = R(q_pose)·Exp(δ)."""
    q = quat_multiply(q_pose, quat_exp(pose6[..., 3:]))
    return eye_transform(pose6[..., :3], quat_to_matrix(q))


def obs_camera(glob, eye, ol: ObsLayout):
    """(6 + 8 or 14 or a wide lens' terms,): the eye's frustum (tan_left, tan_right, tan_down, tan_up, near, far)
    and its distortion coefficients (``dist_slots``; zeros without distortion), taken from the shared block."""
    fr = glob[np.array(ol.frustum)][jnp.asarray(ol.eye_group)[eye]]
    if ol.dist is None:
        return jnp.concatenate([fr, jnp.zeros((8,), glob.dtype)])
    return jnp.concatenate([fr, glob[np.array(ol.dist)][jnp.asarray(ol.eye_dist)[eye]]])


def camera_columns(ol: ObsLayout, eye: int) -> np.ndarray:
    """Positions in the shared block of ``obs_camera``'s entries for ``eye`` (−1: a zero entry)."""
    cols = list(ol.frustum[ol.eye_group[eye]])
    cols += list(ol.dist[ol.eye_dist[eye]]) if ol.dist is not None else [-1] * 8
    return np.array(cols, int)


def camera_active(ol: ObsLayout) -> np.ndarray:
    """The entries of ``obs_camera`` the residuals depend on: the four tangents, near/far only with observed
    depth, the distortion model's own coefficients (OpenCV's order: its first N_DIST)."""
    act = [0, 1, 2, 3] + ([4, 5] if ol.has_depth else [])
    if ol.dist is not None:
        act += [6 + j for j in range(ol.n_dist)]
    return np.array(act, int)


def eye_columns(ol: ObsLayout) -> np.ndarray:
    """Positions in the shared block of the entries the eye transforms depend on (IPD or stereo relation)."""
    if ol.stereo == "ipd":
        return np.array([ol.ipd], int)
    if ol.stereo == "free":
        return np.array(ol.rel_pos + ol.rel_rot, int)
    return np.zeros((0,), int)


def obs_pixel(p, cam, ol: ObsLayout):
    """OpenCV pixel (2,), NDC z and eye depth −z of the eye-frame point ``p`` through the camera ``cam``
    (``obs_camera``): the perspective divide and OpenCV's distortion (or a wide lens, ``lens_project``), then
    T_can and T_vp in frustum tangents."""
    W, H = ol.image_size
    z = p[2]
    tiny = jnp.asarray(1e-12, p.dtype)
    zs = jnp.where(z < -tiny, z, -tiny)
    if ol.lens:
        a, b, _ = lens_project(ol.lens, cam[6:6 + ol.n_dist], p)
    else:
        a, b = p[0] / -zs, p[1] / -zs
        if ol.dist is not None:
            a, b = _distort(a, b, cam[6:])
    tl, tr, td, tu, n, f = (cam[j] for j in range(6))
    x_ndc = (2 * a - (tr + tl)) / (tr - tl)
    y_ndc = (2 * b - (tu + td)) / (tu - td)
    u = (W / 2) * x_ndc + (W - 1) / 2
    v = flip_rows((H / 2) * y_ndc + (H - 1) / 2, H)   # T_vp's y row (3.49), then the pixel flip
    ndc_z = (2 / (n - f)) * (n + f - f * n / zs) - (n + f) / (n - f)
    return jnp.stack([u, v]), ndc_z, -z


def obs_predict(pose6, glob, q_pose, q_rel, point, eye, ol: ObsLayout):
    """One observation: OpenCV pixel (2,), NDC z and eye depth −z of ``point`` seen by ``eye`` (0 left,
    1 right, 2 mono) from the rig pose (position, rotation increment δ about ``q_pose``).

    The one projection model of the fitter (the chain of §3.4–3.5 in frustum tangents, with OpenCV's
    distortion), composed of ``obs_eye_transforms``, ``obs_camera`` and ``obs_pixel``: every residual,
    Jacobian and report of ``camfit.fit`` comes from these three.
    """
    E = obs_eye_transforms(pose6, glob, q_pose, q_rel, ol)[eye]
    return obs_pixel(E[:, :3] @ point + E[:, 3], obs_camera(glob, eye, ol), ol)


def _residual_from_eye(p, cam, d, ol: ObsLayout, robust: bool):
    uv, ndc_z, _ = obs_pixel(p, cam, ol)
    r = uv - d["pixel"]
    if robust and ol.loss != "l2":
        r = r * robust_factor(jnp.sum(r * r), ol.loss, ol.loss_scale)
    if "sqrt_weight" in d:   # the observation's weight on its squared pixel error (``FitProblem.weights``)
        r = r * d["sqrt_weight"]
    if ol.has_depth:
        r = jnp.concatenate([r, jnp.where(d["depth_mask"], (ndc_z - d["depth"]) / ol.depth_sigma, 0.0)[None]])
    return r


def obs_residual(pose6, glob, qref, d, ol: ObsLayout, robust: bool = True):
    """One observation's residual: (u, v) predicted − observed (robust-scaled), then the depth row if any.

    ``qref`` (P + 1, 4): the reference rotations of the rig poses and (last) of the stereo relation;
    ``d``: a dict of this observation's ``pose``, ``point``, ``pixel``, ``eye`` (and ``depth``, ``depth_mask``).
    """
    E = obs_eye_transforms(pose6, glob, qref[d["pose"]], qref[-1], ol)[d["eye"]]
    return _residual_from_eye(E[:, :3] @ d["point"] + E[:, 3], obs_camera(glob, d["eye"], ol), d, ol, robust)


def _cameras(glob, ol: ObsLayout):
    return jnp.stack([obs_camera(glob, i, ol) for i in range(3)])                   # (3, 14)


def _eye_points(EJ, d, table):
    """Σⱼ EJ[pose, eye][:, j, …]·X̃ⱼ per observation: the eye-frame points (and their derivatives) of the
    (P, 3, 3, 4, …) eye transforms. ``table`` (static): None, or (image_pose, image_eye) when the rows come
    grouped by image, n rows each (``image_rows``): then each image's transform is read once.

    The 4-term sum is written out: as a contraction XLA makes it a batched matrix product of tiny matrices
    (one library call per observation or image, far slower than the elementwise sum it fuses into)."""
    X = d["point"]
    if table is None:
        E = EJ[d["pose"], d["eye"]]                                                 # (M, 3, 4, …)
        x = X.reshape(X.shape + (1,) * (E.ndim - 3))[:, None]                       # (M, 1, 3, 1…)
        return E[:, :, 3] + E[:, :, 0] * x[:, :, 0] + E[:, :, 1] * x[:, :, 1] + E[:, :, 2] * x[:, :, 2]
    ip, ie = (np.array(t) for t in table)
    I = ip.size
    B = EJ[ip, ie][:, None]                                                         # (I, 1, 3, 4, …)
    x = X.reshape((I, -1, 1, 3) + (1,) * (B.ndim - 4))                             # (I, n, 1, 3, 1…)
    out = (B[:, :, :, 3] + B[:, :, :, 0] * x[:, :, :, 0] + B[:, :, :, 1] * x[:, :, :, 1]
           + B[:, :, :, 2] * x[:, :, :, 2])
    return out.reshape((X.shape[0], 3) + B.shape[4:])


def obs_jacobians(pose, glob, qref, d, ol: ObsLayout, eyes: tuple, robust: bool = True, every_column: bool = False,
                  table=None, glob_cols=None):
    """Every observation's residual r (M, k) and its Jacobian blocks ∂r/∂pose (M, k, 6) and ∂r/∂glob (M, k, G).

    The derivatives of ``obs_residual`` by the chain rule through its three parts, each by forward mode on
    its own small function: the eye transforms once per rig pose (6 + the IPD or stereo-relation columns),
    the eye-frame point p = E·X̃ (linear in E), and the pixel of p through the eye's camera once per
    observation (3 + 14 columns). Equal to ``jax.jacfwd`` of ``obs_residual`` (tests/fit/test_engine.py), and
    far cheaper than it: no small matrix products per observation. ``eyes``: the eye codes present (static).
    Columns the residuals cannot depend on (near/far without depth, coefficients beyond the distortion
    model's) are zero unless ``every_column`` (the report's Jacobian, fixed columns included). ``table``:
    see ``_eye_points``. ``glob_cols`` (static): the positions in the shared block whose columns ∂r/∂glob
    holds, in that order (default: all G; the engine asks for the free ones only).
    """
    JE, E = _eye_jacobians(pose, qref[:pose.shape[0]], glob, qref[-1], ol)           # (P, 3, 3, 4, 6 + e)
    pdp = _eye_points(jnp.concatenate([E[..., None], JE], -1), d, table)            # (M, 3, 1 + 6 + e)
    p, dp = pdp[..., 0], pdp[..., 1:]
    act = camera_active(ol) if not every_column else np.arange(6 + (len(ol.dist[0]) if ol.dist is not None else 0))
    Jw, r = _pixel_jacobians(p, _cameras(glob, ol), d, ol, eyes, act, robust, table)   # (M, k, 3 + active)
    # ∂r/∂z = ∂r/∂p · ∂p/∂z, the 3-term sum written out: as a reduction XLA makes it a batched matrix product of
    # 2 × 3 by 3 × 7 per observation, a library call far slower than this elementwise loop.
    Jz = sum(Jw[..., j, None] * dp[:, None, j] for j in range(3))                    # (M, k, 6 + e)
    Jg = _shared_columns(Jz[..., 6:], Jw[..., 3:], r, d["eye"], ol, eyes, act, glob.shape[-1], glob_cols)
    return r, Jz[..., :6], Jg


def _pixel_jacobians(p, cams, d, ol: ObsLayout, eyes: tuple, act: np.ndarray, robust: bool, table):
    """Each observation's residual r (M, k) and its derivatives (M, k, 3 + len(act)) in (the eye-frame point
    ``p`` (M, 3), the entries ``act`` of its eye's camera ``cams`` (3, 14)), by forward mode per observation."""
    pos = {int(j): a for a, j in enumerate(act)}

    def pix(pp, cam, dd):
        def f(w):
            # The camera with w's entries where it is active, put together entry by entry: ``.at[act].set``
            # (a scatter) costs more kernels per evaluation (BENCHMARKS.md).
            full = jnp.stack([w[3 + pos[j]] if j in pos else cam[j] for j in range(cam.shape[-1])])
            r = _residual_from_eye(w[:3], full, dd, ol, robust)
            return r, r
        return jax.jacfwd(f, has_aux=True)(jnp.concatenate([pp, cam[act]]))

    # Each observation's camera: broadcast where one eye sees everything or the rows come by image (``table``:
    # each image's camera over its rows), gathered per observation otherwise (the gather is the slower way).
    if len(eyes) == 1:
        return jax.vmap(pix, in_axes=(0, None, 0))(p, cams[eyes[0]], d)
    if table is None:
        return jax.vmap(pix)(p, cams[d["eye"]], d)
    n_img = len(table[1])
    cam_img = jnp.stack([cams[int(i)] for i in table[1]])                            # (I, 14)

    def by_img(a):
        return a.reshape((n_img, -1) + a.shape[1:])

    Jw, r = jax.vmap(jax.vmap(pix, in_axes=(0, None, 0)))(by_img(p), cam_img, jax.tree.map(by_img, d))
    return Jw.reshape((-1,) + Jw.shape[2:]), r.reshape((-1,) + r.shape[2:])


def _shared_columns(J_eye, J_cam, r, e, ol: ObsLayout, eyes: tuple, act: np.ndarray, G: int, glob_cols):
    """∂r/∂glob (M, k, len(glob_cols) or G): the eye transforms' columns ``J_eye`` (M, k, e) and the cameras'
    ``J_cam`` (M, k, len(act)) of the observations' eyes ``e``, each placed at its position in the shared block
    (one stack, no products with a 0/1 matrix); zeros where the residuals cannot depend on an entry."""
    zero = jnp.zeros(r.shape, r.dtype)
    cols = [zero] * G
    for j, c in enumerate(eye_columns(ol)):
        cols[int(c)] = J_eye[..., j]
    for i in eyes:
        here = None if len(eyes) == 1 else (e == i)[:, None]
        for a, c in enumerate(camera_columns(ol, i)[act]):
            v = J_cam[..., a] if here is None else jnp.where(here, J_cam[..., a], 0.0)
            cols[int(c)] = v if cols[int(c)] is zero else cols[int(c)] + v
    keep = range(G) if glob_cols is None else [int(c) for c in glob_cols]
    return jnp.stack([cols[c] for c in keep], -1) if len(keep) else jnp.zeros(r.shape + (0,), r.dtype)


@functools.partial(jax.jit, static_argnums=4)
def _eye_jacobians(pose, q, glob, q_rel, ol: ObsLayout):
    """Each rig pose's eye transforms E (P, 3, 3, 4) (``obs_eye_transforms`` of ``pose`` (P, 6) about the
    rotations ``q`` (P, 4)) and their derivatives (P, 3, 3, 4, 6 + e) with respect to (the pose block, the
    entries of ``glob`` that ``eye_columns`` names).

    By the chain rule, written out: E = Off·T with T = [A | t] = T_eye(position, R) and R = R(q)·Exp(δ), so
    ∂T/∂position_k = [0 | −A·e_k] and ∂T/∂δ_k = −[ω_k]ₓ·T with ω_k = J_r(δ)·e_k (``rotvec_right_jacobian``); the
    offsets Off (3 small transforms, the same for every pose) by forward mode on ``_eye_offsets``. Equal to
    ``jax.jacfwd`` of ``obs_eye_transforms`` (tests/fit/test_engine.py) with half its kernel launches. Jitted on
    its own, so that the engine's Jacobian and the report's (the same shapes) share one trace."""
    ec = eye_columns(ol)
    T = _rig_transform(pose, q)[:, :3, :]                                            # (P, 3, 4): [A | t]

    def offsets(x):
        return _eye_offsets(glob.at[ec].set(x), q_rel, ol.stereo, ol.ipd, ol.rel_pos, ol.rel_rot)

    Off = offsets(glob[ec])                                                          # (3, 4, 4)
    # The 3- and 4-term sums written out (as contractions XLA makes them batched products of tiny matrices).
    # T's bottom row is (0, 0, 0, 1): its term adds to the last column only.
    E = sum(Off[None, :, :3, j, None] * T[:, None, None, j, :] for j in range(3)).at[..., 3].add(Off[None, :, :3, 3])
    A = T[:, :, :3]
    omega = jnp.swapaxes(rotvec_right_jacobian(pose[:, 3:]), -1, -2)                 # (P, k, 3): ω_k
    cols = jnp.swapaxes(T, -1, -2)                                                   # (P, 4, 3): T's columns
    dT_rot = -jnp.moveaxis(jnp.cross(omega[:, None, :, :], cols[:, :, None, :]), -1, 1)   # (P, 3, 4, k)
    dT_pos = jnp.concatenate([jnp.zeros(A.shape + (3,), A.dtype), -A[:, :, None, :]], 2)  # (P, 3, 4, k)
    dT = jnp.concatenate([dT_pos, dT_rot], -1)                                       # (P, 3, 4, 6)
    JE = sum(Off[None, :, :3, j, None, None] * dT[:, None, None, j] for j in range(3))   # (P, 3, 3, 4, 6)
    if ec.size:
        dOff = jax.jacfwd(offsets)(glob[ec])[:, :3]                                  # (3, 3, 4, e)
        JEe = sum(dOff[None, :, :, j, None, :] * T[:, None, None, j, :, None] for j in range(3)) \
            .at[..., 3, :].add(dOff[None, :, :, 3, :])
        JE = jnp.concatenate([JE, JEe], -1)
    return JE, E


def image_rows(structure: FitStructure):
    """Each image's observations as rows of one padded table: (idx (I, n) into the observations, w (I, n) 1 for
    a real row, 0 for padding), n the largest count. The linear starts run per image on these rows, so their
    cost grows with the observations, not with images × observations."""
    obs_img = np.array(structure.obs_image)
    rows = [np.nonzero(obs_img == i)[0] for i in range(structure.n_images)]
    n = max(len(r) for r in rows)
    idx = np.stack([np.resize(r, n) if len(r) else np.zeros(n, int) for r in rows])
    w = (np.arange(n)[None, :] < np.array([len(r) for r in rows])[:, None]).astype(np.float64)
    return idx, w


@functools.lru_cache(maxsize=64)
def image_table(structure: FitStructure):
    """``obs_jacobians``' ``table`` (image_pose, image_eye) when the observations come grouped by image, the
    same number each (a bucketed problem's: ``_buckets.py``), else None."""
    I, M = structure.n_images, structure.n_obs
    if M % I or structure.obs_image != tuple(np.repeat(np.arange(I), M // I).tolist()):
        return None
    return structure.image_pose, structure.image_eye


def depth_arrays(depth, depth_mask, n_obs: int, dtype):
    """(depth, depth_mask) for the model's functions: zeros and no observed depth where ``depth`` is None (and a
    mask of False where only the mask is None)."""
    if depth is None:
        return jnp.zeros(n_obs, dtype), jnp.zeros(n_obs, bool)
    return depth, jnp.zeros(n_obs, bool) if depth_mask is None else depth_mask


def obs_data(points, pixels, depth, depth_mask, structure: FitStructure, weights=None) -> dict:
    """The per-observation arrays of ``obs_residual`` (leading axis: the M observations); ``weights`` (M,)
    or None (all 1: the residuals are then not scaled at all)."""
    obs_img = np.array(structure.obs_image)
    d = dict(pose=jnp.asarray(np.array(structure.image_pose)[obs_img]),
             point=points[np.array(structure.obs_point)], pixel=pixels,
             eye=jnp.asarray(np.array(structure.image_eye)[obs_img]))
    if structure.has_depth:
        d["depth"] = depth
        d["depth_mask"] = depth_mask
    if weights is not None:
        d["sqrt_weight"] = jnp.sqrt(jnp.asarray(weights, pixels.dtype))
    return d


def observation_jacobian(theta, qref, points, pixels, depth, depth_mask, layout: Layout, structure: FitStructure,
                         model: FitModel):
    """The plain (non-robust) residuals r (M, k) and their Jacobian blocks J (M, k, 6 + G) with respect to each
    observation's pose block (tangent coordinates) and the shared block, every column (fixed ones too)."""
    ol = obs_layout(layout, structure, model)
    d = obs_data(points, pixels, depth, depth_mask, structure)
    r, Jp, Jg = obs_jacobians(theta[pose_columns(layout)], theta[global_columns(layout)], qref, d, ol,
                              structure.eyes_present, robust=False, every_column=True, table=image_table(structure))
    return r, jnp.concatenate([Jp, Jg], -1)


def dense_jacobian(r_blocks, J_blocks, layout: Layout, structure: FitStructure) -> tuple[np.ndarray, np.ndarray]:
    """The flat residual vector and its Jacobian with respect to all of θ (numpy) from ``observation_jacobian``'s
    blocks; rows in ``residuals``' order (the pixel rows of every observation, then the depth rows)."""
    r_blocks, J_blocks = np.asarray(r_blocks), np.asarray(J_blocks)
    M = structure.n_obs
    pc, gc = pose_columns(layout), global_columns(layout)
    pose = np.array(structure.image_pose)[np.array(structure.obs_image)]
    cols = np.concatenate([pc[pose], np.broadcast_to(gc, (M, gc.size))], 1)      # (M, 6 + G) θ indices
    rows = [2 * np.arange(M), 2 * np.arange(M) + 1] + ([2 * M + np.arange(M)] if structure.has_depth else [])
    n_rows = M * len(rows)
    J = np.zeros((n_rows, layout.size))
    r = np.zeros(n_rows)
    for k, rk in enumerate(rows):
        J[rk[:, None], cols] = J_blocks[:, k, :]
        r[rk] = r_blocks[:, k]
    return r, J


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
    return T_rig, _eye_offsets(theta, qref[-1], layout.stereo, layout.ipd, layout.rel_pos, layout.rel_rot)


def _distort(a, b, coeffs):
    """OpenCV's distortion on normalised OpenCV coordinates (x, y) = (a, −b) in seed axes."""
    xy = distort_normalized(jnp.stack([a, -b], -1), coeffs)
    return xy[..., 0], -xy[..., 1]


def residuals(theta, qref, points, pixels, depth, depth_mask, layout: Layout, structure: FitStructure,
              model: FitModel, robust: bool = True, weights=None):
    """Flat residual vector: (u, v) pixel errors per observation (× √weight), then depth errors (NDC z /
    depth_sigma) (``obs_residual`` vmapped; the depth rows come after all the pixel rows)."""
    ol = obs_layout(layout, structure, model)
    d = obs_data(points, pixels, depth, depth_mask, structure, weights)
    pose = theta[pose_columns(layout)][d["pose"]]
    glob = theta[global_columns(layout)]
    r = jax.vmap(lambda p, dd: obs_residual(p, glob, qref, dd, ol, robust))(pose, d)
    out = [r[:, :2].reshape(-1)]
    if structure.has_depth:
        out.append(r[:, 2])
    return jnp.concatenate(out)
