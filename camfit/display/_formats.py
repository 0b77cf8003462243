"""What a display calibration returns and writes: the eye (``DisplayEye``), the screen (``DisplayScreen``), the
whole result (``DisplayCalibration``) and their display RESULT.json objects (docs/formats.md)."""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from .._json_fields import image_size as read_size
from .._json_fields import check_keys, number, require, vector
from ..camera import frustum_to_fov
from ..camera._pixels import check_image_size, check_pixel_convention, eye_to_opencv_frame, flip_pixels
from ..geometry._quaternion import quat_canonical, quat_from_matrix, quat_normalize, quat_to_matrix
from ..geometry._rotvec import matrix_to_rotvec
from . import _model as dm

EYE_NAMES = ("left", "right", "mono")
SCREEN_FIELDS = ("eye", "image_size", "reference_eye", "quaternion_wxyz", "tangents", "inverse_distance", "stddev",
                 "eye_mean", "eye_spread", "pixel_sigma", "derived")   # ``DisplayScreen.to_dict``'s
TANGENT_FIELDS = ("tan_left", "tan_right", "tan_down", "tan_up")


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
        pixel_convention = check_pixel_convention(pixel_convention)
        e = np.asarray(position, dtype=np.float64).reshape(1, 3)
        c = jax.tree.map(np.asarray, dm.screen_cameras_fn(tuple(self.image_size))(
            jnp.asarray(self.params()[None]), jnp.asarray(self.quaternion_wxyz[None]),
            jnp.asarray(self.reference_eye[None]), jnp.asarray(e), jnp.zeros(1, int)))
        return make_eye(c.P[0], c.T_eye_head[0], c.K[0], c.tangents[0], 0.0, c.distance[0], self.image_size,
                        pixel_convention, rms=float("nan"), converged=True, iterations=0, stddev={},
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
    def from_dict(cls, d, field: str = "screen", strict: bool = True) -> "DisplayScreen":
        """The screen of a display RESULT.json's object ``d`` (at ``field``); ``strict``: an unknown field is a
        ValueError naming it and the nearest known one, else a ``UserWarning``."""
        if not isinstance(d, Mapping):
            raise ValueError(f"field `{field}` must be an object (a screen of a display RESULT.json).")
        unknown = check_keys(dict(d), SCREEN_FIELDS, field, strict=strict)
        unknown += check_keys(d.get("tangents"), TANGENT_FIELDS, f"{field}.tangents", strict=strict)
        for name in unknown:
            warnings.warn(f"screen field `{name}` is not a known field and is ignored.", UserWarning, stacklevel=2)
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
                         for k in TANGENT_FIELDS])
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


def screens_from_dict(doc, field: str = "screens", strict: bool = True) -> dict:
    """The ``DisplayScreen`` per eye name of a display RESULT.json (its ``screens`` object, or the whole document);
    ``strict``: an unknown eye name or screen field is a ValueError naming it, else a ``UserWarning``."""
    if isinstance(doc, Mapping) and "screens" in doc and doc.get("kind") == "display_calibration":
        doc = doc["screens"]
    if not isinstance(doc, Mapping) or not doc:
        raise ValueError(f"field `{field}` must be an object of screens by eye name (from model 'screen').")
    for name in check_keys(dict(doc), EYE_NAMES, field, strict=strict):
        warnings.warn(f"screen `{name}` names no eye and is ignored.", UserWarning, stacklevel=2)
    return {k: DisplayScreen.from_dict(v, f"{field}.{k}", strict) for k, v in doc.items() if k in EYE_NAMES}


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


def _pixel_matrix(H: int, convention: str) -> np.ndarray:
    """The 3×3 map of OpenCV pixels to ``convention``'s, read off ``flip_pixels`` (identity for OpenCV)."""
    if convention == "opencv":
        return np.eye(3)
    at = flip_pixels(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), H)
    A = np.eye(3)
    A[:2, 2] = at[0]
    A[:2, 0], A[:2, 1] = at[1] - at[0], at[2] - at[0]
    return A


def make_eye(P_cv, T, K, tans, skew, dist, size, convention, *, rms, converged, iterations, stddev, residuals):
    """The ``DisplayEye`` of an eye's OpenCV camera (P_cv, T_eye_head, K), its tangents and screen distance
    ``dist`` (NaN: unknown), in pixel ``convention``."""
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
