"""VR rigs: a headset's two eyes (IPD, per-eye frusta) and where the headset is.

Convention (camfit's, see docs/formats.md): a rig pose is the *cyclopean* eye —
its centre ``position`` e in the world and its orientation R_world_eye as a unit
quaternion (w, x, y, z) — and the left and right eyes sit at ∓ipd/2 on its x̂
(3.50)-(3.52), with the same orientation. Orientations are drawn as yaw, pitch,
roll (3.19), R = R_y(α) R_x(β) R_z(γ), so pitch β = +90° looks straight up and
−90° straight down; they are stored as quaternions, never as angles.

A headset's eyes have asymmetric frusta, mirror images of each other: each eye
sees further to its own side (the *outer* half-angle) than towards the nose
(the *inner* one), and usually further down than up.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

import camfit

ADULT_IPD_RANGE = (0.054, 0.074)   # metres: the adult range
ADULT_IPD_MEAN, ADULT_IPD_SD = 0.063, 0.0036  # Dodgson (2004): mean ≈ 63 mm, sd ≈ 3.6 mm


def _rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


@dataclasses.dataclass(frozen=True)
class Rig:
    """The fixed hardware: IPD (metres; None for a single eye) and a frustum (l, r, b, t, n, f) per eye.

    ``frusta`` maps "left"/"right" (stereo) or "mono" to a (6,) array in the
    seed's convention (f < n < 0).
    """

    ipd: float | None
    frusta: dict

    @property
    def eyes(self) -> tuple[str, ...]:
        return tuple(self.frusta)

    @property
    def stereo(self) -> bool:
        return self.ipd is not None


@dataclasses.dataclass(frozen=True)
class RigPose:
    """Where the headset is: the cyclopean eye's centre ``position`` (3,) and ``quaternion_wxyz`` (4,) = R_world_eye."""

    position: np.ndarray
    quaternion_wxyz: np.ndarray

    @property
    def R_world_eye(self) -> np.ndarray:
        with jax.enable_x64(True):
            return np.asarray(camfit.quat_to_matrix(np.asarray(self.quaternion_wxyz, np.float64)))

    @property
    def T_eye_world(self) -> np.ndarray:
        """T_eye (3.36): world → cyclopean eye."""
        with jax.enable_x64(True):
            return np.asarray(camfit.eye_transform(np.asarray(self.position, np.float64), self.R_world_eye))

    @property
    def T_world_eye(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R_world_eye
        T[:3, 3] = self.position
        return T

    @property
    def ypr(self) -> tuple[float, float, float]:
        """(yaw, pitch, roll) in radians (3.19); at gimbal lock roll is reported as 0 (camfit.matrix_to_ypr)."""
        with jax.enable_x64(True):
            a = camfit.matrix_to_ypr(self.R_world_eye)
        return float(a.yaw), float(a.pitch), float(a.roll)


def sample_ipd(rng, low: float = ADULT_IPD_RANGE[0], high: float = ADULT_IPD_RANGE[1]) -> float:
    """An IPD (metres) from the adult distribution (normal, mean 63 mm, sd 3.6 mm) restricted to [low, high]."""
    rng = _rng(rng)
    if not (0 < low < high):
        raise ValueError(f"arguments `low` and `high` must satisfy 0 < low < high, got {low}, {high}.")
    for _ in range(1000):
        t = rng.normal(ADULT_IPD_MEAN, ADULT_IPD_SD)
        if low <= t <= high:
            return float(t)
    return float(rng.uniform(low, high))


def frustum_from_angles(angle_left, angle_right, angle_up, angle_down, near=-0.1, far=-100.0) -> np.ndarray:
    """(l, r, b, t, n, f) from OpenXR angles in radians (camfit.fov_to_frustum)."""
    with jax.enable_x64(True):
        return np.asarray(camfit.fov_to_frustum(np.array([angle_left, angle_right, angle_up, angle_down],
                                                         np.float64), near, far))


def headset_frusta(rng, *, outer_deg: float = 50.0, inner_deg: float = 42.0, up_deg: float = 44.0,
                   down_deg: float = 50.0, jitter_deg: float = 2.0, near: float = -0.1, far: float = -100.0
                   ) -> dict:
    """Mirrored asymmetric frusta {"left", "right"} like a real headset's.

    The left eye's angle_left is −outer and angle_right +inner; the right eye
    the mirror image. Each half-angle gets an independent uniform jitter of
    ±``jitter_deg`` (the same for both eyes, so they stay mirror images), to
    vary headsets between seeds.
    """
    rng = _rng(rng)
    o, i, u, d = (np.deg2rad(v + rng.uniform(-jitter_deg, jitter_deg)) for v in (outer_deg, inner_deg, up_deg,
                                                                                 down_deg))
    return {"left": frustum_from_angles(-o, i, u, -d, near, far),
            "right": frustum_from_angles(-i, o, u, -d, near, far)}


def camera_frustum(rng, *, half_h_deg: float = 32.0, half_v_deg: float = 25.0, asym_deg: float = 3.0,
                   near: float = -0.1, far: float = -100.0) -> np.ndarray:
    """One eye (a mono camera): half-angles about ``half_h_deg`` × ``half_v_deg``, off-centre by up to ±``asym_deg``."""
    rng = _rng(rng)
    sh, sv = rng.uniform(-asym_deg, asym_deg, 2)
    h, v = half_h_deg, half_v_deg
    return frustum_from_angles(*np.deg2rad([-(h - sh), h + sh, v + sv, -(v - sv)]), near, far)


def make_rig(rng, *, stereo: bool = True, ipd: float | None = None, shared_frustum: bool = False,
             near: float = -0.1, far: float = -100.0) -> Rig:
    """A random rig: IPD from the adult range (unless given) and headset frusta; or one camera when not ``stereo``.

    With ``shared_frustum`` both eyes get the left eye's frustum (the seed's
    rig, 3.50-3.52, where one frustum serves both eyes).
    """
    rng = _rng(rng)
    if not stereo:
        return Rig(None, {"mono": camera_frustum(rng, near=near, far=far)})
    t = sample_ipd(rng) if ipd is None else float(ipd)
    if not (np.isfinite(t) and t > 0):
        raise ValueError(f"argument `ipd` must be a positive number of metres, got {ipd!r}.")
    fr = headset_frusta(rng, near=near, far=far)
    if shared_frustum:
        fr = {"left": fr["left"], "right": fr["left"].copy()}
    return Rig(t, fr)


def orientation_from_ypr(yaw, pitch, roll) -> np.ndarray:
    """Unit quaternion (w ≥ 0) of R_y(yaw) R_x(pitch) R_z(roll) (3.19), angles in radians."""
    with jax.enable_x64(True):
        R = camfit.ypr_to_matrix(float(yaw), float(pitch), float(roll))
        return np.asarray(camfit.geometry.quat_canonical(camfit.quat_from_matrix(R)))


def random_orientation(rng, *, pitch_deg: float | None = None, roll_deg: float = 30.0) -> np.ndarray:
    """A headset orientation (quaternion wxyz) looking anywhere.

    Yaw is uniform; pitch is given, or drawn so that the view direction is
    uniform on the sphere (pitch = asin(U(−1, 1)), which reaches ±90°, straight
    up and down); roll is uniform in ±``roll_deg``.
    """
    rng = _rng(rng)
    yaw = rng.uniform(-np.pi, np.pi)
    pitch_draw = np.arcsin(rng.uniform(-1.0, 1.0))
    pitch = pitch_draw if pitch_deg is None else np.deg2rad(float(pitch_deg))
    if not abs(pitch) <= np.pi / 2 + 1e-12:
        raise ValueError(f"argument `pitch_deg` must lie in [−90, 90], got {pitch_deg}.")
    roll = rng.uniform(-1.0, 1.0) * np.deg2rad(roll_deg)
    return orientation_from_ypr(yaw, pitch, roll)


def random_rig_pose(rng, *, pitch_deg: float | None = None, roll_deg: float = 30.0,
                    box=((-2.0, 2.0), (1.2, 2.0), (-2.0, 2.0))) -> RigPose:
    """A headset anywhere in the room ``box`` (x, y, z ranges in metres; y is up) looking anywhere."""
    rng = _rng(rng)
    q = random_orientation(rng, pitch_deg=pitch_deg, roll_deg=roll_deg)
    e = np.array([rng.uniform(*box[0]), rng.uniform(*box[1]), rng.uniform(*box[2])])
    return RigPose(e, q)


def view_tangents(rig: Rig, margin: float = 0.9, union: bool = False) -> np.ndarray:
    """(tan_left, tan_right, tan_down, tan_up) seen by every eye of the rig, shrunk towards the axis by ``margin``.

    With ``union`` the window seen by *some* eye (the smallest one holding all the eyes' windows).
    """
    F = np.stack([np.asarray(f, np.float64) for f in rig.frusta.values()])
    an = -F[:, 4]
    lo, hi = (np.min, np.max) if union else (np.max, np.min)
    tl, tr, td, tu = lo(F[:, 0] / an), hi(F[:, 1] / an), lo(F[:, 2] / an), hi(F[:, 3] / an)
    c_h, c_v = (tl + tr) / 2, (td + tu) / 2
    return np.array([c_h + margin * (tl - c_h), c_h + margin * (tr - c_h),
                     c_v + margin * (td - c_v), c_v + margin * (tu - c_v)])


def _rotate_about(axis, angle) -> np.ndarray:
    with jax.enable_x64(True):
        return np.asarray(camfit.rotvec_to_matrix(np.asarray(axis, np.float64) * float(angle)))


def orbit_poses(rng, n_poses: int, target, R_world_frame, *, distance_range=(0.5, 1.0), max_tilt_deg: float = 35.0,
                max_roll_deg: float = 25.0, jitter: float = 0.0) -> list[RigPose]:
    """Headset poses looking at ``target`` from the front (+z side) of a frame R_world_frame (3×3).

    A multi-view calibration sequence: each view direction is the frame's −z
    tilted by up to ``max_tilt_deg`` about a random axis in the frame's plane;
    the eye sits at a distance drawn from ``distance_range`` and looks at the
    target moved by up to ``jitter`` metres in the plane (so the target is not
    always at the image centre); the look-at up vector is the frame's ŷ (never
    parallel to the view, so (3.38) is regular), then the eye rolls by up to
    ±``max_roll_deg``. Pose 0 views head-on, untilted and unrolled.
    """
    rng = _rng(rng)
    if isinstance(n_poses, bool) or not isinstance(n_poses, (int, np.integer)) or n_poses < 1:
        raise ValueError(f"argument `n_poses` must be an integer ≥ 1, got {n_poses!r}.")
    if not 0 <= max_tilt_deg < 80:
        raise ValueError(f"argument `max_tilt_deg` must lie in [0, 80), got {max_tilt_deg}.")
    B = np.asarray(R_world_frame, np.float64)
    c = np.asarray(target, np.float64).reshape(3)
    poses = []
    for k in range(n_poses):
        d = rng.uniform(*distance_range)
        if k == 0:
            tilt, phi, roll, off = 0.0, 0.0, 0.0, np.zeros(2)
        else:
            tilt = np.deg2rad(max_tilt_deg) * np.sqrt(rng.uniform())
            phi = rng.uniform(-np.pi, np.pi)
            roll = np.deg2rad(max_roll_deg) * rng.uniform(-1, 1)
            off = rng.uniform(-jitter, jitter, 2)
        axis = B[:, 0] * np.cos(phi) + B[:, 1] * np.sin(phi)
        view = _rotate_about(axis, tilt) @ (-B[:, 2])
        aim = c + B[:, 0] * off[0] + B[:, 1] * off[1]
        e = aim - d * view
        with jax.enable_x64(True):
            R = np.asarray(camfit.camera.look_at_rotation(e, aim, B[:, 1]))
        R = R @ _rotate_about([0.0, 0.0, 1.0], roll)
        with jax.enable_x64(True):
            q = np.asarray(camfit.geometry.quat_canonical(camfit.quat_from_matrix(R)))
        poses.append(RigPose(e, q))
    return poses
