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
  alignments worse (median leave-one-out 5.15 against 4.96 px), so the skew
  is not needed there;
- ``model="screen"``: one screen per eye name, rigid in the head frame and
  shared by every session (its pose and pixel pitch: 8 dof), and one eye centre
  per eye and session (3 dof). ``screen=`` holds a previous result's screens
  fixed: only the eye centres are fitted (the quick re-calibration after
  putting the headset on again), by default with a Gaussian prior on each
  centre from the wearings the screens were fitted on (``eye_prior``).

The numbers are in ``_display_model.py``; rotations are updated in the tangent
space and the least squares go through ``camfit.fit._solvers`` (optimistix
Levenberg–Marquardt). Robust losses wrap the residuals as the fitter does
(``camfit.fit._model.robust_factor``): ‖r̃‖² = ρ(‖r‖²).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import jax.numpy as jnp
import numpy as np

from .._compile_cache import bucket_size
from .._checks import is_concrete
from .._json_fields import image_size as read_size
from .._json_fields import number, require, vector
from ..camera import frustum_to_fov
from ..camera._pixels import check_image_size, flip_pixels
from ..fit._result import identifiability
from ..camera._pixels import eye_to_opencv_frame
from ..geometry._quaternion import (quat_canonical, quat_exp, quat_from_matrix, quat_multiply, quat_normalize,
                                    quat_to_matrix)
from ..geometry._rotvec import matrix_to_rotvec
from . import _model as dm

MODELS = ("dlt", "frustum", "screen")
LOSSES = ("linear", "huber", "cauchy")
PIXEL_CONVENTIONS = ("opencv", "seed")
EYE_NAMES = ("left", "right", "mono")
MIN_ALIGNMENTS = {"dlt": 6, "frustum": 6}     # the linear start (SPAAM's DLT) needs 6 for both
MIN_SCREEN_EYE = 2                             # 3 unknowns per eye centre, 2 equations per alignment
OUTLIER_FACTOR = 3.0                           # robust losses: a point off by more than this × loss_scale
MIN_EYE_SPREAD = 0.001                         # m, added in quadrature to the wearings' eye spread (the prior)
DEFAULT_EYE_SPREAD = 0.01                      # m, the prior's spread when the screen saw one wearing only
MIRROR_MIN_ALIGNMENTS = 8                      # the mirror test needs 2N − 11 ≥ 5 spare equations
MIN_PIXEL_SIGMA = 0.1                          # px, floor of the screen fit's noise estimate


# ----------------------------------------------------------------------------------------------------------
# results


@dataclasses.dataclass
class DisplayEye:
    """One eye of one session: the display's projection of head-frame points.

    - ``P`` (3, 4): homogeneous head-frame point → pixel in ``pixel_convention``
      (``P_opencv``: the same in OpenCV pixels);
    - ``eye_position`` (3,), ``T_eye_head`` (4, 4): the eye centre and the head → eye
      transform (camfit's eye axes: x right, y up, looking down −z);
    - ``frustum`` (l, r, b, t, n, f) and ``fov`` (OpenXR angles left, right, up,
      down, radians). For "dlt"/"frustum" only the tangents are known and n is
      −0.1; for "screen" n is minus the distance from the eye to its screen plane;
    - ``K``, ``R``, ``rvec``, ``tvec``: OpenCV's camera (OpenCV pixels; ``K[0, 1]``
      is SPAAM's skew, which ``cv2.projectPoints`` ignores);
    - ``rms_px``, ``converged``, ``iterations``, ``stddev`` (by parameter name,
      None where not identifiable), ``residuals_px`` (predicted − observed, in
      ``pixel_convention``), ``n_alignments``.
    """

    P: np.ndarray
    P_opencv: np.ndarray
    eye_position: np.ndarray
    T_eye_head: np.ndarray
    frustum: np.ndarray
    fov: np.ndarray
    K: np.ndarray
    R: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray
    skew: float
    rms_px: float
    converged: bool
    iterations: int
    stddev: dict
    residuals_px: np.ndarray
    n_alignments: int
    image_size: tuple
    pixel_convention: str

    def project(self, points) -> np.ndarray:
        """Pixels (N, 2), in ``pixel_convention``, of head-frame points (N, 3) (NaN behind the eye)."""
        X = np.asarray(points, dtype=np.float64)
        h = X @ self.P[:, :3].T + self.P[:, 3]
        depth = X @ self.P_opencv[2, :3] + self.P_opencv[2, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            out = h[:, :2] / h[:, 2:3]
        out[depth <= 0] = np.nan
        return out


@dataclasses.dataclass
class DisplayScreen:
    """A display's (virtual) screen, rigid in the head frame.

    Stored as seen from ``reference_eye`` a (head frame): the rotation
    R_head_screen (``quaternion_wxyz``; its columns are the screen's x̂ along its
    rows to the right, ŷ up, ẑ towards the viewer), the four edge tangents
    (left, right, down, up) and ``inverse_distance`` ι = 1/|n| of the screen plane
    from a. Derived: ``distance``, ``corners`` (lower-left, lower-right,
    upper-right, upper-left outer pixel edges), ``centre``, ``pixel_pitch`` (m per
    pixel along x, y) and ``size_m``.
    """

    eye: str
    image_size: tuple
    reference_eye: np.ndarray
    quaternion_wxyz: np.ndarray
    tangents: np.ndarray
    inverse_distance: float
    stddev: dict = dataclasses.field(default_factory=dict)
    eye_mean: np.ndarray | None = None
    eye_spread: np.ndarray | None = None
    pixel_sigma: float | None = None

    @property
    def R_head_screen(self) -> np.ndarray:
        return np.asarray(quat_to_matrix(jnp.asarray(self.quaternion_wxyz)))

    @property
    def distance(self) -> float:
        return 1.0 / self.inverse_distance if self.inverse_distance > 0 else math.inf

    @property
    def corners(self) -> np.ndarray:
        d = self.distance
        tl, tr, td, tu = self.tangents
        local = np.array([[tl, td, -1.0], [tr, td, -1.0], [tr, tu, -1.0], [tl, tu, -1.0]]) * d
        return self.reference_eye + local @ self.R_head_screen.T

    @property
    def centre(self) -> np.ndarray:
        return self.corners.mean(0)

    @property
    def size_m(self) -> np.ndarray:
        c = self.corners
        return np.array([np.linalg.norm(c[1] - c[0]), np.linalg.norm(c[3] - c[0])])

    @property
    def pixel_pitch(self) -> np.ndarray:
        return self.size_m / np.asarray(self.image_size, dtype=np.float64)

    @classmethod
    def from_corners(cls, lower_left, lower_right, upper_left, image_size, reference_eye, eye: str = "mono"):
        """The screen with these three outer corners (head frame) seen from ``reference_eye``.

        The corners must span a rectangle (right angle at ``lower_left``) with the
        reference point in front of it (on the side its normal x̂ × ŷ points to).
        """
        W, H = check_image_size(image_size)
        pa, pb, pc, a = (np.asarray(v, dtype=np.float64).reshape(3) for v in
                         (lower_left, lower_right, upper_left, reference_eye))
        vr, vu = pb - pa, pc - pa
        if np.linalg.norm(vr) == 0 or np.linalg.norm(vu) == 0:
            raise ValueError("arguments `lower_left`, `lower_right`, `upper_left` must be three distinct corners.")
        vr, vu = vr / np.linalg.norm(vr), vu / np.linalg.norm(vu)
        if abs(vr @ vu) > 1e-9:
            raise ValueError("arguments `lower_right` − `lower_left` and `upper_left` − `lower_left` must be "
                             "perpendicular (a rectangle).")
        vn = np.cross(vr, vu)
        R = np.stack([vr, vu, vn], -1)
        dist = -(pa - a) @ vn
        if not dist > 0:
            raise ValueError("argument `reference_eye` must lie in front of the screen (its normal side).")
        qa, qb, qc = ((p - a) @ R for p in (pa, pb, pc))
        tans = np.array([qa[0], qb[0], qa[1], qc[1]]) / dist
        q = np.asarray(quat_canonical(quat_from_matrix(jnp.asarray(R))))
        return cls(eye, (W, H), a, q, tans, 1.0 / dist)

    def params(self) -> np.ndarray:
        """The model's row (δ = 0, tangents, ι) with ``quaternion_wxyz`` as its reference rotation."""
        return np.concatenate([np.zeros(3), self.tangents, [self.inverse_distance]])

    def eye_at(self, position, pixel_convention: str = "opencv") -> DisplayEye:
        """The eye at ``position`` (head frame) that looks through this screen (no fit statistics)."""
        e = np.asarray(position, dtype=np.float64).reshape(1, 3)
        P, T, K, tans, dist = (np.asarray(v) for v in dm.screen_cameras_fn(tuple(self.image_size))(
            jnp.asarray(self.params()[None]), jnp.asarray(self.quaternion_wxyz[None]),
            jnp.asarray(self.reference_eye[None]), jnp.asarray(e), jnp.zeros(1, int)))
        return _make_eye(P[0], T[0], K[0], tans[0], 0.0, dist[0], self.image_size, pixel_convention,
                         rms=float("nan"), converged=True, iterations=0, stddev={},
                         residuals=np.zeros((0, 2)))

    def to_dict(self) -> dict:
        c = self.corners
        return dict(
            eye=self.eye, image_size=list(self.image_size), reference_eye=self.reference_eye.tolist(),
            quaternion_wxyz=self.quaternion_wxyz.tolist(),
            tangents=dict(zip(("tan_left", "tan_right", "tan_down", "tan_up"), self.tangents.tolist())),
            inverse_distance=float(self.inverse_distance),
            stddev=self.stddev,
            eye_mean=None if self.eye_mean is None else np.asarray(self.eye_mean).tolist(),
            eye_spread=None if self.eye_spread is None else np.asarray(self.eye_spread).tolist(),
            pixel_sigma=self.pixel_sigma,
            derived=dict(distance_m=_finite_or_none(self.distance),
                         centre=_list_or_none(self.centre), pixel_pitch_m=_list_or_none(self.pixel_pitch),
                         size_m=_list_or_none(self.size_m),
                         corners=dict(zip(("lower_left", "lower_right", "upper_right", "upper_left"),
                                          (_list_or_none(v) for v in c)))),
        )

    @classmethod
    def from_dict(cls, d, field: str = "screen") -> "DisplayScreen":
        if not isinstance(d, Mapping):
            raise ValueError(f"field `{field}` must be an object (a screen of a display RESULT.json).")
        eye = require(d, "eye", f"{field}.eye")
        if eye not in EYE_NAMES:
            raise ValueError(f"field `{field}.eye` must be one of {EYE_NAMES}, got {eye!r}.")
        size = read_size(require(d, "image_size", f"{field}.image_size"), f"{field}.image_size")
        a = np.array(vector(require(d, "reference_eye", f"{field}.reference_eye"), 3, f"{field}.reference_eye"))
        q = np.array(vector(require(d, "quaternion_wxyz", f"{field}.quaternion_wxyz"), 4, f"{field}.quaternion_wxyz"))
        if np.linalg.norm(q) == 0:
            raise ValueError(f"field `{field}.quaternion_wxyz` must not be zero.")
        t = require(d, "tangents", f"{field}.tangents")
        tans = np.array([number(require(t, k, f"{field}.tangents.{k}"), f"{field}.tangents.{k}")
                         for k in ("tan_left", "tan_right", "tan_down", "tan_up")])
        if not (tans[0] < tans[1] and tans[2] < tans[3]):
            raise ValueError(f"field `{field}.tangents` must have tan_left < tan_right and tan_down < tan_up.")
        inv = number(require(d, "inverse_distance", f"{field}.inverse_distance"), f"{field}.inverse_distance")
        mean = spread = sigma = None
        if d.get("eye_mean") is not None and d.get("eye_spread") is not None and d.get("pixel_sigma") is not None:
            mean = np.array(vector(d["eye_mean"], 3, f"{field}.eye_mean"))
            spread = np.array(vector(d["eye_spread"], 3, f"{field}.eye_spread"))
            sigma = number(d["pixel_sigma"], f"{field}.pixel_sigma")
            if np.any(spread <= 0) or sigma <= 0:
                raise ValueError(f"fields `{field}.eye_spread` and `{field}.pixel_sigma` must be positive.")
        return cls(eye, size, a, np.asarray(quat_normalize(jnp.asarray(q))), tans, inv,
                   dict(d.get("stddev") or {}), mean, spread, sigma)


@dataclasses.dataclass
class DisplayCalibration:
    """What ``calibrate_display`` returns.

    ``sessions[i][eye]`` is a ``DisplayEye``; ``ipd[i]`` (``ipd_stddev[i]``) the
    distance between the left and right eye centres of session i (None without
    both eyes); ``screens`` the fitted or given ``DisplayScreen`` per eye name
    (model "screen"). ``rank``/``n_free``/``unidentifiable``/``null_combinations``
    come from ``camfit.fit._result.identifiability`` on the Jacobian at the
    optimum.
    """

    model: str
    image_size: tuple
    pixel_convention: str
    loss: str
    loss_scale: float
    sessions: list
    ipd: list
    ipd_stddev: list
    screens: dict | None
    screens_fixed: bool
    rank: int
    n_free: int
    unidentifiable: list
    null_combinations: list
    warnings: list

    @property
    def converged(self) -> bool:
        return all(e.converged for s in self.sessions for e in s.values())

    def to_dict(self) -> dict:
        """The display RESULT.json (docs/formats.md)."""
        sess = []
        for i, s in enumerate(self.sessions):
            d = {eye: _eye_dict(e) for eye, e in s.items()}
            d["ipd"] = self.ipd[i]
            d["ipd_stddev"] = self.ipd_stddev[i]
            sess.append(d)
        return dict(
            kind="display_calibration", model=self.model, image_size=list(self.image_size),
            pixel_convention=self.pixel_convention, loss=self.loss, loss_scale=self.loss_scale,
            status=dict(converged=self.converged, warnings=self.warnings),
            rank=self.rank, n_free=self.n_free, unidentifiable=self.unidentifiable,
            null_combinations=self.null_combinations,
            screens_fixed=self.screens_fixed,
            screens=None if self.screens is None else {k: v.to_dict() for k, v in self.screens.items()},
            sessions=sess,
        )


def screens_from_dict(doc, field: str = "screens") -> dict:
    """The ``DisplayScreen`` per eye name of a display RESULT.json (its ``screens`` object, or the whole document)."""
    if isinstance(doc, Mapping) and "screens" in doc and doc.get("kind") == "display_calibration":
        doc = doc["screens"]
    if not isinstance(doc, Mapping) or not doc:
        raise ValueError(f"field `{field}` must be an object of screens by eye name (from model 'screen').")
    return {k: DisplayScreen.from_dict(v, f"{field}.{k}") for k, v in doc.items()}


def _finite_or_none(x):
    return float(x) if np.isfinite(x) else None


def _list_or_none(v):
    v = np.asarray(v, dtype=np.float64)
    return v.tolist() if np.all(np.isfinite(v)) else None


def _eye_dict(e: DisplayEye) -> dict:
    R_he = e.T_eye_head[:3, :3].T
    q = np.asarray(quat_canonical(quat_from_matrix(jnp.asarray(R_he))))
    fov = dict(zip(("angle_left", "angle_right", "angle_up", "angle_down"), e.fov.tolist()))
    return dict(
        P=e.P.tolist(), eye_position=e.eye_position.tolist(), T_eye_head=e.T_eye_head.tolist(),
        frustum=dict(zip("lrbtnf", e.frustum.tolist())), fov=fov, skew=e.skew,
        opencv=dict(K=e.K.tolist(), R=e.R.tolist(), rvec=e.rvec.tolist(), tvec=e.tvec.tolist(), dist=[0.0] * 5),
        openxr=dict(fov=dict(angleLeft=fov["angle_left"], angleRight=fov["angle_right"],
                             angleUp=fov["angle_up"], angleDown=fov["angle_down"]),
                    pose=dict(orientation=dict(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])),
                              position=dict(zip("xyz", e.eye_position.tolist())))),
        rms_px=e.rms_px, converged=e.converged, iterations=e.iterations, n_alignments=e.n_alignments,
        stddev=e.stddev, residuals_px=e.residuals_px.tolist(),
    )


# ----------------------------------------------------------------------------------------------------------
# input


def _pixel_matrix(H: int, convention: str) -> np.ndarray:
    """The 3×3 map of OpenCV pixels to ``convention``'s, read off ``flip_pixels`` (identity for OpenCV)."""
    if convention == "opencv":
        return np.eye(3)
    at = flip_pixels(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), H)
    A = np.eye(3)
    A[:2, 2] = at[0]
    A[:2, 0], A[:2, 1] = at[1] - at[0], at[2] - at[0]
    return A


@dataclasses.dataclass
class _Unit:
    session: int
    eye: str
    X: np.ndarray        # (N, 3)
    uv: np.ndarray       # (N, 2), OpenCV pixels

    @property
    def name(self) -> str:
        return f"sessions[{self.session}]['{self.eye}']"


def _read_sessions(sessions, H: int, convention: str) -> list[_Unit]:
    if isinstance(sessions, Mapping) or not isinstance(sessions, (list, tuple)) or not sessions:
        raise ValueError("argument `sessions` must be a non-empty list of sessions (dicts from eye name to "
                         "{'points', 'pixels'}).")
    units = []
    for i, s in enumerate(sessions):
        if not isinstance(s, Mapping) or not s:
            raise ValueError(f"argument `sessions[{i}]` must be a non-empty dict from eye name to alignments.")
        for eye, a in s.items():
            if eye not in EYE_NAMES:
                raise ValueError(f"argument `sessions[{i}]` names an unknown eye {eye!r} (use one of "
                                 f"{', '.join(EYE_NAMES)}).")
            name = f"sessions[{i}]['{eye}']"
            if not isinstance(a, Mapping) or "points" not in a or "pixels" not in a:
                raise ValueError(f"argument `{name}` must be a dict with 'points' (N, 3) and 'pixels' (N, 2).")
            arrs = []
            for key, k in (("points", 3), ("pixels", 2)):
                v = a[key]
                if not is_concrete(v):
                    raise ValueError(f"argument `{name}['{key}']` must be concrete values, not traced.")
                try:
                    v = np.asarray(v, dtype=np.float64)
                except (TypeError, ValueError) as err:
                    raise ValueError(f"argument `{name}['{key}']` must be an array of numbers.") from err
                if v.ndim != 2 or v.shape[1] != k:
                    raise ValueError(f"argument `{name}['{key}']` must have shape (N, {k}), got {v.shape}.")
                if not np.all(np.isfinite(v)):
                    raise ValueError(f"argument `{name}['{key}']` holds NaN or infinite values.")
                arrs.append(v)
            X, px = arrs
            if len(X) != len(px):
                raise ValueError(f"argument `{name}` has {len(X)} points but {len(px)} pixels.")
            uv = px if convention == "opencv" else flip_pixels(px, H)
            units.append(_Unit(i, eye, X, np.asarray(uv, dtype=np.float64)))
    return units


def _check_count(u: _Unit, need: int, model: str, why: str) -> None:
    if len(u.X) < need:
        raise ValueError(f"argument `{u.name}` has {len(u.X)} alignments; model {model!r} needs at least {need} "
                         f"({why}).")


def _check_spread(u: _Unit) -> None:
    """The DLT needs points off one line (one ray) and off one plane."""
    c = u.X - u.X.mean(0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[0] == 0 or s[1] <= 1e-6 * s[0]:
        raise ValueError(f"argument `{u.name}`: all points lie on one ray (one line), which cannot fix a projection; "
                         "align points in other directions.")
    if s[2] <= 1e-6 * s[0]:
        raise ValueError(f"argument `{u.name}`: all points lie in one plane, which cannot fix a 3×4 projection; "
                         "align points at several depths.")


def _bucket(n: int, least: int = 16) -> int:
    return bucket_size(n, least)


def _pad_units(units: list[_Unit], n_units: int | None = None):
    """(X (U, N, 3), uv (U, N, 2), w (U, N)) with N a power of two; padded rows repeat a point, weight 0."""
    N = _bucket(max(len(u.X) for u in units))
    U = n_units or len(units)
    X = np.zeros((U, N, 3))
    uv = np.zeros((U, N, 2))
    w = np.zeros((U, N))
    for k in range(U):
        u = units[k % len(units)]
        n = len(u.X)
        X[k], uv[k] = u.X[np.arange(N) % n], u.uv[np.arange(N) % n]
        w[k, :n] = 1.0
    return X, uv, w


def _mirror_error(u: _Unit, convention: str) -> ValueError:
    return ValueError(f"argument `pixel_convention` ({convention!r}): the data fit a mirror image: is "
                      f"`pixel_convention` right? ({u.name}: the points lie behind the eye of every proper camera "
                      "that fits them)")


# ----------------------------------------------------------------------------------------------------------
# statistics


def _stats(J, r, names, keep_rows, sigma2=None):
    """(rank, unidentifiable, combos, cov, sd dict) of J at the optimum, as fit/_result.py: σ²(JᵀJ)⁻¹, column-scaled,
    σ² = SSR/(m − rank) unless given."""
    Jk, rk = J[keep_rows], r[keep_rows]
    rank, unident, combos = identifiability(Jk, list(names))
    p = J.shape[1]
    dof = len(rk) - rank
    if sigma2 is None:
        sigma2 = float(np.sum(rk ** 2)) / dof if dof > 0 else float("nan")
    cs = np.linalg.norm(Jk, axis=0)
    cs = np.where(cs > 0, cs, 1.0)
    Js = Jk / cs
    cov = sigma2 * np.linalg.pinv(Js.T @ Js, rcond=1e-12, hermitian=True) / np.outer(cs, cs) if p else np.zeros((0, 0))
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    stddev = {n: (None if n in unident or not np.isfinite(sd[j]) else float(sd[j])) for j, n in enumerate(names)}
    return rank, unident, combos, cov, stddev


def _keep_rows(res, w, loss, scale):
    """Rows (2 per alignment) that count in σ² and JᵀJ: real alignments, and with a robust loss not the outliers."""
    e = np.linalg.norm(res, axis=-1)
    keep = w > 0
    if loss != "linear":
        keep &= e <= OUTLIER_FACTOR * scale
    return np.repeat(keep.reshape(-1), 2)


def _make_eye(P_cv, T, K, tans, skew, dist, size, convention, *, rms, converged, iterations, stddev, residuals):
    W, H = size
    A = _pixel_matrix(H, convention)
    near = -float(dist) if np.isfinite(dist) and dist > 0 else -0.1
    far = min(dm.FAR, 10 * near)
    fr = np.concatenate([np.asarray(tans) * -near, [near, far]])
    R_cv, t_cv = eye_to_opencv_frame(np.asarray(T))
    e = -T[:3, :3].T @ T[:3, 3]
    fov = np.asarray(frustum_to_fov(jnp.asarray(fr))) if np.all(np.isfinite(fr)) and fr[0] < fr[1] and \
        fr[2] < fr[3] else np.full(4, np.nan)
    res = residuals if convention == "opencv" else residuals * np.array([1.0, -1.0])
    return DisplayEye(A @ P_cv, np.asarray(P_cv), e, np.asarray(T), fr, fov, np.asarray(K), R_cv,
                      np.asarray(matrix_to_rotvec(jnp.asarray(R_cv))), t_cv, float(skew), float(rms),
                      bool(converged), int(iterations), stddev, res, len(residuals), (W, H), convention)


# ----------------------------------------------------------------------------------------------------------
# the fits


def calibrate_display(sessions, image_size, *, model: str, pixel_convention: str = "opencv", screen=None,
                      loss: str = "linear", loss_scale: float = 5.0, refine: bool = True,
                      eye_prior: bool = True) -> DisplayCalibration:
    """Calibrate a head-mounted display's eyes from alignments; no initial guess (see the module docstring).

    ``image_size`` is the display's (W, H) in pixels; ``pixel_convention`` is
    "opencv" (origin at the centre of the top-left pixel, v down) or "seed"
    (the chapter's: bottom-left, y up). ``screen`` (model "screen" only): a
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
    if model not in MODELS:
        raise ValueError(f"argument `model` must be one of {', '.join(map(repr, MODELS))}, got {model!r}.")
    if pixel_convention not in PIXEL_CONVENTIONS:
        raise ValueError(f"argument `pixel_convention` must be 'opencv' or 'seed', got {pixel_convention!r}.")
    if loss not in LOSSES:
        raise ValueError(f"argument `loss` must be one of {', '.join(map(repr, LOSSES))}, got {loss!r}.")
    if not (isinstance(loss_scale, (int, float)) and loss_scale > 0 and math.isfinite(loss_scale)):
        raise ValueError(f"argument `loss_scale` must be a positive number of pixels, got {loss_scale!r}.")
    if screen is not None and model != "screen":
        raise ValueError(f"argument `screen` is for model 'screen' only, got model {model!r}.")
    units = _read_sessions(sessions, H, pixel_convention)
    n_sessions = len(sessions)
    if model == "screen":
        screens = None
        if isinstance(screen, DisplayCalibration):
            if screen.screens is None:
                raise ValueError("argument `screen` is a result of model "
                                 f"{screen.model!r}, which has no screens (use a model 'screen' result).")
            screen = screen.screens
        if screen is not None:
            screens = screen if all(isinstance(v, DisplayScreen) for v in getattr(screen, "values", lambda: [])()) \
                else screens_from_dict(screen, "screen")
            for eye, s in screens.items():
                if tuple(s.image_size) != size:
                    raise ValueError(f"argument `screen['{eye}']` is for a {s.image_size[0]}×{s.image_size[1]} "
                                     f"display, but `image_size` is {W}×{H}.")
        out = _fit_screen(units, size, pixel_convention, screens, loss, float(loss_scale), eye_prior)
    else:
        out = _fit_units(units, size, pixel_convention, model, loss, float(loss_scale), refine)
    eyes, rank, n_free, unident, combos, warnings, pos_cov, screens_out = out
    sess = [dict() for _ in range(n_sessions)]
    for u, e in zip(units, eyes):
        sess[u.session][u.eye] = e
    ipd, ipd_sd = [], []
    for i, s in enumerate(sess):
        if "left" in s and "right" in s:
            d = s["left"].eye_position - s["right"].eye_position
            t = float(np.linalg.norm(d))
            g = np.concatenate([d, -d]) / t
            li = next(k for k, u in enumerate(units) if u.session == i and u.eye == "left")
            ri = next(k for k, u in enumerate(units) if u.session == i and u.eye == "right")
            C = pos_cov(li, ri)
            ipd.append(t)
            ipd_sd.append(None if C is None else float(np.sqrt(max(g @ C @ g, 0.0))))
        else:
            ipd.append(None)
            ipd_sd.append(None)
    for u, e in zip(units, eyes):
        if not e.converged:
            warnings.append(f"{u.name}: the solver stopped without converging.")
    return DisplayCalibration(model, size, pixel_convention, loss, float(loss_scale), sess, ipd, ipd_sd,
                              screens_out, screen is not None, rank, n_free, unident, combos, warnings)


def _eye_starts(size, R, a, tans, inv, X, uv, w):
    """``dm.eye_start_fn`` over the units, padded to a power of two (fewer compilations)."""
    U = len(X)
    Ub = _bucket(U, 1)
    idx = np.arange(Ub) % U
    e0, cond = dm.eye_start_fn(size)(R[idx], a[idx], tans[idx], inv[idx], X[idx], uv[idx], w[idx])
    return np.asarray(e0)[:U], np.asarray(cond)[:U]


def _unit_starts(units, size, convention, robust, warnings):
    """Per-unit linear starts (padded, vmapped): (P (U,3,4), θ₀ (U,11), q_ref (U,4)), after the mirror test.

    ``robust``: of SPAAM's plain DLT and the Cauchy-reweighted one, the start that puts the points in front of
    the eye with the smaller median pixel error; else the plain DLT. A start with the points behind the eye
    whose upside-down image fits a proper camera means the wrong pixel convention (tested from 8 alignments).
    """
    for u in units:
        _check_spread(u)
    U = len(units)
    Ub = _bucket(U, 1)
    X, uv, w = _pad_units(units, Ub)
    plain, rob, flip_depth = dm.unit_start_fn(size)(X, uv, w)
    plain, rob = [tuple(np.asarray(v) for v in c) for c in (plain, rob)]
    flip_depth = np.asarray(flip_depth)
    use_rob = np.zeros(Ub, bool)
    if robust:
        ok_p, ok_r = plain[3] > 0, rob[3] > 0
        use_rob = ok_r & (~ok_p | (rob[4] < plain[4]))
    P, th, q, med = (np.where(use_rob.reshape((-1,) + (1,) * (a.ndim - 1)), b, a) for a, b in zip(plain[:4], rob[:4]))
    for k, u in enumerate(units):
        if not np.all(np.isfinite(th[k])):
            raise ValueError(f"argument `{u.name}`: the alignments do not determine a projection (the DLT is singular).")
        if med[k] < 0:
            # With fewer alignments a 3×4 fits noise in either orientation, and the test means nothing.
            if flip_depth[k] > 0 and len(u.X) >= MIRROR_MIN_ALIGNMENTS:
                raise _mirror_error(u, convention)
            warnings.append(f"{u.name}: the linear start puts the points behind the eye (too few or too noisy "
                            "alignments for a 3×4 matrix).")
    return P, th, q, (X, uv, w), Ub


def _fit_units(units, size, convention, model, loss, scale, refine):
    for u in units:
        _check_count(u, MIN_ALIGNMENTS[model], model, "11 unknowns of a 3×4 matrix, 2 equations per alignment"
                     if model == "dlt" else "its linear start is SPAAM's DLT: 11 unknowns, 2 equations per alignment")
    skew = model == "dlt"
    warnings = []
    P0, th0, q, (X, uv, w), Ub = _unit_starts(units, size, convention, not (model == "dlt" and not refine), warnings)
    p = 11 if skew else 10
    th0 = th0[:, :p]
    if model == "dlt" and not refine:
        th, ok, steps = th0, np.ones(Ub, bool), np.zeros(Ub, int)
    else:
        th, ok, steps = (np.asarray(v) for v in dm.unit_solve_fn(size, skew)(
            th0, q, X, uv, w, dm.LOSS_CODES[loss], scale))
    P, T, K, r, J = (np.asarray(v) for v in dm.unit_outputs_fn(size, skew)(th, q, X, uv, w))
    eyes, rank, n_free, unident, combos, covs = [], 0, 0, [], [], []
    names = dm.UNIT_NAMES[:p]
    for k, u in enumerate(units):
        n = len(u.X)
        Pk = P[k]
        if model == "dlt" and not refine:
            Pk = P0[k]     # the algebraic DLT itself (its decomposition is th0)
        res = r[k, :n]
        if model == "dlt" and not refine:
            h = u.X @ Pk[:, :3].T + Pk[:, 3]
            res = h[:, :2] / h[:, 2:3] - u.uv
        keep = _keep_rows(r[k], w[k], loss, scale)
        rk, un, co, cov, sd = _stats(J[k], r[k].reshape(-1), names, keep)
        rank += rk
        n_free += p
        unident += [f"{u.name}.{s}" for s in un]
        combos += [{f"{u.name}.{a}": v for a, v in c.items()} for c in co]
        covs.append(cov[:3, :3])
        rms = float(np.sqrt(np.mean(np.sum(res ** 2, -1))))
        eyes.append(_make_eye(Pk, T[k], K[k], th[k, 6:10], th[k, 10] if skew else 0.0, np.nan, size, convention,
                              rms=rms, converged=bool(ok[k]), iterations=int(steps[k]), stddev=sd,
                              residuals=res))

    def pos_cov(i, j):
        C = np.zeros((6, 6))
        C[:3, :3], C[3:, 3:] = covs[i], covs[j]
        return C

    return eyes, rank, n_free, unident, combos, warnings, pos_cov, None


def _mean_quaternion(qs):
    qs = np.asarray(qs, dtype=np.float64)
    s = np.where(qs @ qs[0] < 0, -1.0, 1.0)
    m = (qs * s[:, None]).mean(0)
    return m / np.linalg.norm(m)


def _screen_starts(units, eye_names, size, convention, loss, scale, warnings):
    """Each screen's parameter row, q_ref and reference point, and the eye centres of the units with ≥ 6
    alignments, from per-unit frustum fits of those units (all in one vmapped call)."""
    big = [k for k, u in enumerate(units) if len(u.X) >= MIN_ALIGNMENTS["frustum"]]
    P0, th0, q, (X, uv, w), Ub = _unit_starts([units[k] for k in big], size, convention, True, warnings)
    th, ok, _ = (np.asarray(v) for v in dm.unit_solve_fn(size, False)(
        th0[:, :10], q, X, uv, w, dm.LOSS_CODES[loss], scale))
    qs_all = np.asarray(quat_multiply(jnp.asarray(q), quat_exp(jnp.asarray(th[:, 3:6]))))
    rows, qrefs, anchors = np.zeros((len(eye_names), 8)), np.zeros((len(eye_names), 4)), np.zeros((len(eye_names), 3))
    for s, eye in enumerate(eye_names):
        sel = [j for j, k in enumerate(big) if units[k].eye == eye]
        q_s = _mean_quaternion(qs_all[sel])
        R_s = np.asarray(quat_to_matrix(jnp.asarray(q_s)))
        e = th[sel, 0:3]
        a = e.mean(0)
        tans = th[sel, 6:10]
        Q = (e - a) @ R_s                                     # Rᵀ(e − a) per unit
        lat = Q[:, [0, 0, 1, 1]]
        # t_a − ι·(q_lat + t·q_z) = t for each unit and edge: 4 + 1 unknowns, linear.
        A = np.zeros((4 * len(sel), 5))
        A[:, :4] = np.tile(np.eye(4), (len(sel), 1))
        A[:, 4] = -(lat + tans * Q[:, 2:3]).reshape(-1)
        b = tans.reshape(-1)
        inv = 0.5
        if np.linalg.norm(A[:, 4]) > 1e-9:
            sol = np.linalg.lstsq(A, b, rcond=None)[0]
            if 0.02 <= sol[4] <= 20.0:
                inv = float(sol[4])
        t_a = np.mean(tans + inv * (lat + tans * Q[:, 2:3]), 0)
        rows[s], qrefs[s], anchors[s] = np.concatenate([np.zeros(3), t_a, [inv]]), q_s, a
    return rows, qrefs, anchors, {k: th[j, 0:3] for j, k in enumerate(big)}


def _fit_screen(units, size, convention, screens_given, loss, scale, eye_prior=True):
    eye_names = sorted({u.eye for u in units}, key=EYE_NAMES.index)
    fixed = screens_given is not None
    if fixed:
        missing = [e for e in eye_names if e not in screens_given]
        if missing:
            raise ValueError(f"argument `screen` has no screen for eye {missing[0]!r}, which the sessions name "
                             f"(it has {', '.join(map(repr, screens_given))}).")
        for u in units:
            _check_count(u, MIN_SCREEN_EYE, "screen", "3 unknowns of the eye centre, 2 equations per alignment")
    else:
        for e in eye_names:
            us = [u for u in units if u.eye == e]
            for u in us:
                _check_count(u, MIN_SCREEN_EYE, "screen", "3 unknowns of the eye centre, 2 equations per alignment")
            if not any(len(u.X) >= MIN_ALIGNMENTS["frustum"] for u in us):
                raise ValueError(f"argument `sessions`: no session has 6 alignments for the {e!r} eye, which the "
                                 "screen's linear start needs (or pass `screen=` from a previous calibration).")
            need = 8 + 3 * len(us)
            have = 2 * sum(len(u.X) for u in us)
            if have < need:
                raise ValueError(f"argument `sessions` has {have // 2} alignments for the {e!r} eye; model 'screen' "
                                 f"needs at least {(need + 1) // 2} ({need} unknowns, 2 equations per alignment).")
    S = len(eye_names)
    warnings = []
    unit_screen = np.array([eye_names.index(u.eye) for u in units])
    rows, qrefs, anchors = np.zeros((S, 8)), np.zeros((S, 4)), np.zeros((S, 3))
    pos0 = {}
    if fixed:
        for s, e in enumerate(eye_names):
            sc = screens_given[e]
            rows[s], qrefs[s], anchors[s] = sc.params(), sc.quaternion_wxyz, sc.reference_eye
    else:
        rows, qrefs, anchors, pos0 = _screen_starts(units, eye_names, size, convention, loss, scale, warnings)
    X, uv, w = _pad_units(units)
    R_s = dm.screen_matrix_rotation(rows, qrefs)
    e0, cond = _eye_starts(size, R_s[unit_screen], anchors[unit_screen], rows[unit_screen, 3:7],
                           rows[unit_screen, 7], X, uv, w)
    for k, u in enumerate(units):
        if k not in pos0 and (cond[k] <= 1e-9 or not np.all(np.isfinite(e0[k]))):
            raise ValueError(f"argument `{u.name}`: all alignments lie on one ray from the eye, which cannot fix "
                             "the eye's position; align points in other directions.")
    positions = np.stack([pos0.get(k, e0[k]) for k in range(len(units))])
    U = len(units)
    prior, centre, sigma_px = np.zeros((U, 3)), np.zeros((U, 3)), None
    if fixed and eye_prior:
        for k, u in enumerate(units):
            sc = screens_given[u.eye]
            if sc.eye_spread is not None:
                prior[k], centre[k] = sc.pixel_sigma / np.asarray(sc.eye_spread), sc.eye_mean
        if np.all(prior > 0):
            sigma_px = max(screens_given[u.eye].pixel_sigma for u in units)
            positions = centre.copy()     # the prior's centre is the better start for a few alignments
    args = (jnp.asarray(rows), jnp.asarray(qrefs), jnp.asarray(anchors), jnp.asarray(unit_screen),
            jnp.asarray(X), jnp.asarray(uv), jnp.asarray(w), jnp.asarray(dm.LOSS_CODES[loss]), jnp.asarray(scale),
            jnp.asarray(prior), jnp.asarray(centre))
    theta0 = positions.reshape(-1) if fixed else np.concatenate([rows.reshape(-1), positions.reshape(-1)])
    th, ok, steps = (np.asarray(v) for v in dm.screen_solve_fn(size, S, fixed)(
        jnp.asarray(theta0), args))
    P, T, K, tans, dist, r, J = (np.asarray(v) for v in dm.screen_outputs_fn(size, S, fixed)(jnp.asarray(th), args))
    names = [] if fixed else [f"screen.{e}.{n}" for e in eye_names for n in dm.SCREEN_NAMES]
    names += [f"{u.name}.position.{c}" for u in units for c in "xyz"]
    keep = _keep_rows(r, w, loss, scale)
    if sigma_px is None:
        rank, unident, combos, cov, sd = _stats(J[: len(keep)], r.reshape(-1), names, keep)
    else:   # with the prior rows, and the noise the screen fit measured (a few alignments cannot tell it)
        q_rows = (np.einsum("uji,uj->ui", R_s[unit_screen], th.reshape(-1, 3) - centre) * prior).reshape(-1)
        keep_all = np.concatenate([keep, np.ones(3 * U, bool)])
        rank, unident, combos, cov, sd = _stats(J, np.concatenate([r.reshape(-1), q_rows]), names, keep_all,
                                                sigma2=sigma_px ** 2)
    off = 0 if fixed else 8 * S
    rms_all = []
    eyes = []
    for k, u in enumerate(units):
        n = len(u.X)
        res = r[k, :n]
        rms_all.append(float(np.sqrt(np.mean(np.sum(res ** 2, -1)))))
        usd = {f"position.{c}": sd[f"{u.name}.position.{c}"] for c in "xyz"}
        eyes.append(_make_eye(P[k], T[k], K[k], tans[k], 0.0, dist[k], size, convention, rms=rms_all[-1],
                              converged=bool(ok), iterations=int(steps), stddev=usd, residuals=res))
    if fixed:
        # A wrong pixel convention cannot be fitted by moving the eye: try the mirror image.
        worst = max(rms_all)
        if worst > 0.05 * min(size):
            flipped = [_Unit(u.session, u.eye, u.X, flip_pixels(u.uv, size[1])) for u in units]
            Xf, uvf, wf = _pad_units(flipped)
            ef, _ = _eye_starts(size, R_s[unit_screen], anchors[unit_screen], rows[unit_screen, 3:7],
                                rows[unit_screen, 7], Xf, uvf, wf)
            argsf = args[:4] + (jnp.asarray(Xf), jnp.asarray(uvf), jnp.asarray(wf)) + args[7:]
            thf, _, _ = dm.screen_solve_fn(size, S, fixed)(jnp.asarray(ef.reshape(-1)), argsf)
            rf = np.asarray(dm.screen_outputs_fn(size, S, fixed)(thf, argsf)[5])
            rms_f = max(float(np.sqrt(np.mean(np.sum(rf[k, :len(u.X)] ** 2, -1)))) for k, u in enumerate(units))
            if rms_f < 0.25 * worst:
                raise _mirror_error(units[int(np.argmax(rms_all))], convention)
        screens_out = dict(screens_given)
    else:
        screens_out = {}
        for s, e in enumerate(eye_names):
            row = th[8 * s: 8 * s + 8]
            qs = np.asarray(quat_canonical(quat_normalize(quat_multiply(jnp.asarray(qrefs[s]),
                                                                        quat_exp(jnp.asarray(row[0:3]))))))
            ssd = {n: sd[f"screen.{e}.{n}"] for n in dm.SCREEN_NAMES}
            iv = row[7]
            ssd["distance"] = None if ssd["inverse_distance"] is None or iv <= 0 else ssd["inverse_distance"] / iv ** 2
            sel = [k for k, u in enumerate(units) if u.eye == e]
            pos = th[8 * S:].reshape(-1, 3)[sel]
            R_e = np.asarray(quat_to_matrix(jnp.asarray(qs)))
            spread = np.sqrt(np.var((pos - pos.mean(0)) @ R_e, axis=0, ddof=1) + MIN_EYE_SPREAD ** 2) \
                if len(sel) > 1 else np.full(3, DEFAULT_EYE_SPREAD)
            comp = np.concatenate([r[k, :len(units[k].X)].reshape(-1) for k in sel])
            sigma = max(float(1.4826 * np.median(np.abs(comp))), MIN_PIXEL_SIGMA)
            screens_out[e] = DisplayScreen(e, size, anchors[s].copy(), qs, row[3:7].copy(), float(iv), ssd,
                                           pos.mean(0), spread, sigma)
            if iv <= 0:
                warnings.append(f"screen {e!r}: the fitted screen lies at or beyond infinity (inverse distance "
                                f"{iv:.3g} 1/m); the eye positions do not differ enough to place it.")
        if any(n.endswith("inverse_distance") for n in unident):
            warnings.append("the screen distance is not identifiable from these sessions: every session's eye sits "
                            "at the same place (see `unidentifiable`).")

    def pos_cov(i, j):
        ix = np.r_[off + 3 * i: off + 3 * i + 3, off + 3 * j: off + 3 * j + 3]
        return cov[np.ix_(ix, ix)]

    return eyes, rank, len(names), unident, combos, warnings, pos_cov, screens_out
