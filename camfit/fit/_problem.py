"""The fitting problem: known 3D points, their observed 2D projections, and the model.

Observations are stored flat: row m says which point (``obs_point[m]``) was
seen in which image (``obs_image[m]``) at which OpenCV pixel (``pixels[m]``).
Each image belongs to one eye (``image_eye``: 0 left, 1 right, 2 mono) and one
rig pose (``image_pose``). The structure (indices, sizes, model) is static; the
values (points, pixels, depths) are arrays that ``jax.vmap`` can batch.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Literal

import numpy as np

from ..camera._distortion import DIST_FIELDS
from ..camera._pixels import check_image_size, check_pixel_convention, flip_pixels
from ..numerics import COLLINEAR_RTOL, PLANAR_RTOL, planarity

EYE_CODES = {"left": 0, "right": 1, "mono": 2}
EYE_NAMES = ("left", "right", "mono")
LOSSES = ("l2", "huber", "cauchy")
WIDE_LENSES = ("fisheye", "omnidir", "eucm", "double_sphere")
DISTORTIONS = ("none", "radtan5", "rational8", "thin_prism", "tilted") + WIDE_LENSES
DIST_NAMES = DIST_FIELDS   # OpenCV's order of the distortion coefficients (one home: camera/_distortion.py)


def _hashable(v):
    """A given value as hashable: a list or an array (one value per component) as a tuple of floats."""
    if isinstance(v, np.ndarray) and v.ndim == 0:
        return float(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        try:
            return tuple(float(x) for x in np.ravel(np.asarray(v, dtype=float)))
        except (TypeError, ValueError):
            return tuple(v) if isinstance(v, list) else v   # ``check_given_values`` names what is wrong
    return v


@dataclasses.dataclass(frozen=True)
class FitModel:
    """What is fitted.

    - ``stereo``: ``"ipd"`` — the seed's rig (3.50)-(3.52): eyes at ∓t/2 on the
      cyclopean x̂, t free; ``"free"`` — a general relative rotation and
      translation of the right eye from the left (cv2.stereoCalibrate);
      ``"mono"`` — one eye (chosen automatically when every image is mono).
    - ``frustum``: ``"shared"`` by both eyes (the seed) or ``"per_eye"``.
    - ``distortion``: ``"none"``, ``"radtan5"`` (k1 k2 p1 p2 k3) or
      ``"rational8"`` (+ k4 k5 k6), ``"thin_prism"`` (+ s1 s2 s3 s4, CALIB_THIN_PRISM_MODEL) or ``"tilted"``
      (+ tau_x tau_y, CALIB_TILTED_MODEL), per eye, in OpenCV's order; or a wide lens in place of the
      perspective divide (``camera/_models.py``, skew 0): ``"fisheye"`` (cv2.fisheye's k1–k4),
      ``"omnidir"`` (cv2.omnidir's xi, k1 k2 p1 p2), ``"eucm"`` (alpha, beta) or ``"double_sphere"``
      (xi, alpha).
    - ``loss``: ``"l2"``, ``"huber"`` or ``"cauchy"`` with scale ``loss_scale`` px.
    - ``fixed``: parameter name (or alias: ``near``, ``far``, ``ipd``,
      ``k1`` … ``k6``, ``p1``, ``p2``, ``xi``, ``alpha``, ``beta``) → value, held fixed.
    - ``initial``: parameter name → starting value (overrides the linear start).
    """

    stereo: Literal["ipd", "free", "mono"] = "ipd"
    frustum: Literal["shared", "per_eye"] = "shared"
    distortion: Literal["none", "radtan5", "rational8", "thin_prism", "tilted", "fisheye", "omnidir", "eucm",
                        "double_sphere"] = "none"
    loss: Literal["l2", "huber", "cauchy"] = "l2"
    loss_scale: float = 1.0
    fixed: tuple = ()
    initial: tuple = ()
    near: float = -0.1
    far: float = -100.0
    depth_sigma: float = 1e-3

    def __post_init__(self):
        if self.stereo not in ("ipd", "free", "mono"):
            raise ValueError(f"argument `stereo` must be 'ipd', 'free' or 'mono', got {self.stereo!r}.")
        if self.frustum not in ("shared", "per_eye"):
            raise ValueError(f"argument `frustum` must be 'shared' or 'per_eye', got {self.frustum!r}.")
        if self.distortion not in DISTORTIONS:
            raise ValueError(f"argument `distortion` must be one of {DISTORTIONS}, got {self.distortion!r}.")
        if self.loss not in LOSSES:
            raise ValueError(f"argument `loss` must be one of {LOSSES}, got {self.loss!r}.")
        if not self.loss_scale > 0:
            raise ValueError(f"argument `loss_scale` must be positive, got {self.loss_scale}.")
        # The model is hashed (it keys compiled programs): a given block's values as tuples, lists included.
        for block in ("fixed", "initial"):
            items = getattr(self, block)
            try:
                pairs = tuple(sorted((str(k), _hashable(v)) for k, v in (dict(items).items())))
            except (TypeError, ValueError):
                raise ValueError(f"argument `{block}` must map parameter names to values, got {items!r}.") from None
            object.__setattr__(self, block, pairs)
        if not (self.far < self.near < 0):
            raise ValueError(f"arguments `near` and `far` must satisfy far < near < 0, got {self.near}, {self.far}.")
        check_given_values(self.fixed_dict, "fixed")
        check_given_values(self.initial_dict, "initial")

    @property
    def fixed_dict(self) -> dict:
        return dict(self.fixed)

    @property
    def initial_dict(self) -> dict:
        return dict(self.initial)


_TANGENTS = ("tan_left", "tan_right", "tan_down", "tan_up")


def _given_numbers(key: str, val, field: str) -> np.ndarray:
    try:
        arr = np.atleast_1d(np.asarray(val, dtype=np.float64))
    except (TypeError, ValueError):
        raise ValueError(f"field `{field}.{key}` must be a number or a list of numbers, got {val!r}.") from None
    if arr.ndim != 1 or not np.all(np.isfinite(arr)):
        raise ValueError(f"field `{field}.{key}` must hold finite numbers, got {val!r}.")
    return arr


def check_given_values(spec: dict, field: str) -> None:
    """Refuse ``fixed``/``initial`` values that no valid model has, naming the field: non-numbers, a negative
    IPD, and a frustum whose given tangents are out of order (tan_left ≥ tan_right or tan_down ≥ tan_up:
    a non-positive focal length), as ``make_frustum`` refuses l ≥ r and b ≥ t."""
    vals = {k: _given_numbers(k, v, field) for k, v in spec.items()}
    if "ipd" in vals and np.any(vals["ipd"] < 0):
        raise ValueError(f"field `{field}.ipd` must not be negative, got {spec['ipd']}.")
    tans: dict[str, dict[str, float]] = {}
    for key, arr in vals.items():
        parts = key.split(".")
        if parts[0] != "frustum" or len(parts) not in (2, 3):
            continue
        group = tans.setdefault(parts[1], {})
        if len(parts) == 3 and parts[2] in _TANGENTS and arr.size == 1:
            group[parts[2]] = float(arr[0])
        elif len(parts) == 2 and arr.size >= 4:
            group.update(zip(_TANGENTS, arr[:4].tolist()))
    for g, t in tans.items():
        for lo, hi in (("tan_left", "tan_right"), ("tan_down", "tan_up")):
            if lo in t and hi in t and not t[lo] < t[hi]:
                raise ValueError(f"fields `{field}.frustum.{g}.{lo}` and `.{hi}` must satisfy {lo} < {hi} "
                                 f"(a positive focal length), got {t[lo]} and {t[hi]}.")


@dataclasses.dataclass(frozen=True)
class FitStructure:
    """The static part of a problem: sizes and indices (hashable, so jit can key on it)."""

    image_size: tuple[int, int]
    n_points: int
    n_poses: int
    image_eye: tuple[int, ...]
    image_pose: tuple[int, ...]
    obs_point: tuple[int, ...]
    obs_image: tuple[int, ...]
    has_depth: bool
    planar: bool

    @property
    def n_images(self) -> int:
        return len(self.image_eye)

    @property
    def n_obs(self) -> int:
        return len(self.obs_point)

    @property
    def eyes_present(self) -> tuple[int, ...]:
        return tuple(sorted(set(self.image_eye)))


@dataclasses.dataclass
class FitProblem:
    """A whole problem: structure plus the arrays (points (N,3) world, pixels (M,2) OpenCV, depth (M,) NDC z,
    weights (M,) ≥ 0 of the observations' squared pixel errors, None for all 1)."""

    structure: FitStructure
    points: np.ndarray
    pixels: np.ndarray
    depth: np.ndarray | None = None
    depth_mask: np.ndarray | None = None
    weights: np.ndarray | None = None


@functools.lru_cache(maxsize=64)
def structure_arrays(structure: FitStructure) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The structure's index tuples as read-only int arrays, made once per structure: image_eye, image_pose,
    obs_point, obs_image."""
    out = tuple(np.array(t, int) for t in (structure.image_eye, structure.image_pose, structure.obs_point,
                                            structure.obs_image))
    for a in out:
        a.setflags(write=False)
    return out


def observations_in_use(structure: FitStructure, weights=None) -> np.ndarray:
    """(M,) bool: the observations of weight > 0 (every one when ``weights`` is None)."""
    return np.ones(structure.n_obs, bool) if weights is None else np.asarray(weights) > 0


def make_problem(points, observations, image_size, *, pixel_convention: str = "opencv") -> FitProblem:
    """Build a ``FitProblem`` from world points and a list of images.

    ``observations`` is a list of dicts ``{"eye": "left"|"right"|"mono",
    "rig_pose": int, "point_index": [i, …], "pixels": [[u, v], …]}``, with
    optional ``"ndc_z": [z, …]`` (observed depth after T_can) and ``"weights": [w, …]`` (≥ 0, one per
    point: the weight of its squared pixel error; 0 leaves the observation out of the fit, 2 counts it as
    two observations; a weight ∝ 1/σ² for corners of different accuracy). Pixels are
    OpenCV's (origin at the centre of the top-left pixel, v down) unless
    ``pixel_convention="lavalle"`` ((3.49)'s, origin bottom-left; "seed" is its deprecated name). Raises
    ``ValueError`` naming the field on bad input.
    """
    W, H = check_image_size(image_size)
    pts = _checked_points(points)
    pixel_convention = check_pixel_convention(pixel_convention)
    if not isinstance(observations, (list, tuple)) or len(observations) == 0:
        raise ValueError("argument `observations` must be a non-empty list of images.")
    image_eye, image_pose, obs_point, obs_image, pix, depth, dmask, weights = [], [], [], [], [], [], [], []
    line, plane = planarity(pts) if len(pts) >= 3 else (0.0, 0.0)
    if len(pts) < 3 or line < COLLINEAR_RTOL:
        raise ValueError("argument `points` is degenerate: all points lie on one line (or coincide).")
    planar = bool(plane < PLANAR_RTOL)
    seen_images: dict = {}
    for i, ob in enumerate(observations):
        f = f"observations[{i}]"
        eye, pose, idx, uv = _checked_image(ob, f, len(pts))
        key = (eye, int(pose), idx.tobytes(), uv.tobytes())
        if key in seen_images:
            raise ValueError(f"field `{f}` repeats `observations[{seen_images[key]}]` (same eye, rig pose and "
                             "pixels): one image listed twice would count its evidence twice.")
        seen_images[key] = i
        if pixel_convention == "lavalle":
            uv = flip_pixels(uv, H)
        dz, has_depth = _image_depth(ob, f, len(idx))
        depth.append(dz)
        dmask.append(has_depth)
        weights.append(_image_weights(ob, f, len(idx)))
        image_eye.append(EYE_CODES[eye])
        image_pose.append(int(pose))
        obs_point += idx.astype(int).tolist()
        obs_image += [i] * len(idx)
        pix.append(uv)
    n_poses = _checked_poses(image_eye, image_pose)
    dm = np.concatenate(dmask)
    st = FitStructure((W, H), len(pts), n_poses, tuple(image_eye), tuple(image_pose), tuple(obs_point),
                      tuple(obs_image), bool(dm.any()), planar)
    w = None
    if any(x is not None for x in weights):
        w = np.concatenate([np.ones(len(u)) if x is None else x for x, u in zip(weights, pix)])
    return FitProblem(st, pts, np.concatenate(pix), np.concatenate(depth) if dm.any() else None,
                      dm if dm.any() else None, w)


def _checked_points(points) -> np.ndarray:
    """``points`` as a finite (N, 3) float64 array; ValueError naming the argument otherwise."""
    try:
        pts = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError("argument `points` must be an (N, 3) array of numbers.") from None
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"argument `points` must have shape (N, 3) with N ≥ 1, got {pts.shape}.")
    if not np.all(np.isfinite(pts)):
        raise ValueError("argument `points` holds NaN or infinite values.")
    return pts


def _checked_image(ob, f: str, n_points: int):
    """(eye, rig pose, point indices, pixels as given) of the image ``ob``, the field ``f``; ValueError naming the
    field on a bad entry or on pixels that are one point or one line."""
    if not isinstance(ob, dict):
        raise ValueError(f"field `{f}` must be an object (a dict with eye, point_index, pixels), "
                         f"got {type(ob).__name__}.")
    eye = ob.get("eye")
    if eye not in EYE_CODES:
        raise ValueError(f"field `{f}.eye` must be 'left', 'right' or 'mono', got {eye!r}.")
    pose = ob.get("rig_pose", 0)
    if isinstance(pose, bool) or not isinstance(pose, (int, np.integer)) or pose < 0:
        raise ValueError(f"field `{f}.rig_pose` must be a non-negative integer, got {pose!r}.")
    idx = np.asarray(ob.get("point_index", []))
    try:
        uv = np.asarray(ob.get("pixels", []), dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"field `{f}.pixels` must be a list of pairs [u, v] of numbers.") from None
    if idx.ndim != 1 or len(idx) == 0 or not np.issubdtype(idx.dtype, np.integer):
        raise ValueError(f"field `{f}.point_index` must be a non-empty list of integers.")
    if uv.shape != (len(idx), 2):
        raise ValueError(f"field `{f}.pixels` must hold {len(idx)} pairs [u, v] (one per point_index), "
                         f"got shape {uv.shape}.")
    if np.any(idx < 0) or np.any(idx >= n_points):
        bad = int(idx[(idx < 0) | (idx >= n_points)][0])
        raise ValueError(f"field `{f}.point_index` holds {bad}, out of range for {n_points} points.")
    if len(np.unique(idx)) != len(idx):
        raise ValueError(f"field `{f}.point_index` lists a point twice.")
    if not np.all(np.isfinite(uv)):
        raise ValueError(f"field `{f}.pixels` holds NaN or infinite values.")
    spread = np.linalg.svd(uv - uv.mean(0), compute_uv=False) if len(uv) >= 2 else np.zeros(2)
    if spread[-1] <= 1e-9 * max(spread[0], 1.0):
        raise ValueError(f"field `{f}.pixels` is degenerate: " + ("all pixels are the same point."
                         if spread[0] <= 1e-9 else "all pixels lie on one line."))
    return eye, pose, idx, uv


def _image_depth(ob, f: str, n: int):
    """(depth (n,), observed (n,) bool) of the image ``ob``: its ``ndc_z``, or zeros and False without one."""
    if ob.get("ndc_z") is None:
        return np.zeros(n), np.zeros(n, bool)
    dz = np.asarray(ob["ndc_z"], dtype=np.float64)
    if dz.shape != (n,) or not np.all(np.isfinite(dz)):
        raise ValueError(f"field `{f}.ndc_z` must hold {n} finite numbers.")
    return dz, np.ones(n, bool)


def _image_weights(ob, f: str, n: int):
    """The image's (n,) weights, finite and ≥ 0, or None when it gives none."""
    if ob.get("weights") is None:
        return None
    try:
        wt = np.asarray(ob["weights"], dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"field `{f}.weights` must be a list of numbers.") from None
    if wt.shape != (n,):
        raise ValueError(f"field `{f}.weights` must hold {n} numbers (one per point_index), got shape {wt.shape}.")
    bad = ~np.isfinite(wt) | (wt < 0)
    if np.any(bad):
        j = int(np.argmax(bad))
        raise ValueError(f"field `{f}.weights` must be finite and ≥ 0, got {wt[j]} at index {j}.")
    return wt


def _checked_poses(image_eye: list, image_pose: list) -> int:
    """The number of rig poses; ValueError if mono images mix with stereo ones or a pose has no image."""
    eyes = set(image_eye)
    if 2 in eyes and len(eyes) > 1:
        raise ValueError("argument `observations` mixes 'mono' images with 'left'/'right' ones; use one or the other.")
    n_poses = max(image_pose) + 1
    missing = sorted(set(range(n_poses)) - set(image_pose))
    if missing:
        raise ValueError(f"field `observations[*].rig_pose` skips pose {missing[0]}: every pose 0…{n_poses - 1} "
                         "needs at least one image.")
    return n_poses
