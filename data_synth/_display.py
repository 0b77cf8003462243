"""Synthetic head-mounted-display alignment sessions (SPAAM's procedure) for ``camfit.calibrate_display``.

The published procedure (Tuceryan & Navab 2000; Genc et al. for stereo; the
noise of Axholt et al.): the wearer aligns a crosshair on the display with a
tracked 3D point, about 20 times per eye and wearing. Here:

- the head (tracker) frame has x right, y up and looks down −z (camfit's eye
  axes); the nominal eyes sit at (∓ipd/2, 0, 0), ipd 55–75 mm;
- each eye looks through its own virtual screen, rigid in the head frame:
  ``distance_range`` (1–3 m) in front, 1280 × 1024 square pixels, a horizontal
  field of view in ``fov_deg_range`` (30–40°), its centre a few degrees off the
  eye's axis and the screen tilted by up to ``tilt_deg``;
- between wearings the headset sits differently: both eyes move by one random
  shift of ``shift_range_m`` (a few mm to ~1 cm); every ``slip_every``-th
  session the headset has also slipped, a rotation of ``slip_deg`` (~1°) about a
  pivot on the forehead, which moves each eye by its own amount;
- the alignment points are at depths ``depth_range`` (0.15–2 m) from the eye,
  under pixels spread over the screen; the wearer's pixel error is Student-t
  (3 degrees of freedom: heavy tails) with a standard deviation drawn per
  session from ``noise_px_range`` (2–5 px) on u and on v.

The pixels are camfit's own chain (``camfit.project``) of each eye's off-axis
frustum, built here from the screen's corners (Kooima's generalized perspective
projection), independently of camfit's display model.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

import camfit
from camfit.camera._pixels import check_pixel_convention


def _rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _rot(axis, deg):
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    a = np.deg2rad(deg)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx


def screen_eye(corners: dict, eye_position, image_size):
    """(T_eye_head (4, 4), frustum (6,)) of an eye at ``eye_position`` looking through the screen ``corners``.

    Kooima's construction: the eye's axes are the screen's (x̂ = right, ŷ = up,
    ẑ = x̂ × ŷ towards the eye); l, r, b, t are the corners' offsets from the
    eye's foot on the screen plane and n = −(the eye's distance to the plane).
    """
    pa, pb, pc = (np.asarray(corners[k], dtype=np.float64) for k in ("lower_left", "lower_right", "upper_left"))
    e = np.asarray(eye_position, dtype=np.float64)
    vr = (pb - pa) / np.linalg.norm(pb - pa)
    vu = (pc - pa) / np.linalg.norm(pc - pa)
    vn = np.cross(vr, vu)
    va, vb, vc = pa - e, pb - e, pc - e
    d = -va @ vn
    fr = np.array([vr @ va, vr @ vb, vu @ va, vu @ vc, -d, -100.0])
    T = np.asarray(camfit.eye_transform(e, np.stack([vr, vu, vn], -1)))
    return T, fr


def _pixels(X, T, fr, image_size):
    return np.asarray(camfit.project(X, T, fr, image_size).pixels)


@dataclasses.dataclass
class DisplaySessions:
    """Alignment sessions and their truth.

    ``sessions[i][eye] = {"points": (N, 3), "pixels": (N, 2)}`` is the input of
    ``camfit.calibrate_display``; ``pixels_true`` the same without the wearer's
    error; ``eye_positions[i][eye]`` (3,), ``ipd`` (metres), ``screens[eye]`` the
    corners (and ``distance``, from the nominal eye), ``noise_px[i]`` the
    session's noise scale, ``slipped[i]`` whether the headset slipped.
    """

    image_size: tuple
    pixel_convention: str
    sessions: list
    pixels_true: list
    eye_positions: list
    ipd: float | None
    screens: dict
    noise_px: list
    slipped: list

    def truth_eye(self, i: int, eye: str):
        """(T_eye_head, frustum) of session i's eye, by ``screen_eye``."""
        return screen_eye(self.screens[eye], self.eye_positions[i][eye], self.image_size)

    def subset(self, sessions, first: int | None = None, last: int | None = None) -> list:
        """The given sessions' alignments ``[first:last]`` (for splitting into fit and held-out sets)."""
        return [{eye: {k: np.asarray(v[k])[first:last] for k in ("points", "pixels")}
                 for eye, v in self.sessions[i].items()} for i in sessions]

    def to_dict(self) -> dict:
        """ALIGNMENTS.json (docs/formats.md)."""
        return dict(image_size=list(self.image_size), pixel_convention=self.pixel_convention,
                    sessions=[{eye: {k: np.asarray(v[k]).tolist() for k in ("points", "pixels")}
                               for eye, v in s.items()} for s in self.sessions])

    def truth_dict(self) -> dict:
        return dict(ipd=self.ipd, noise_px=self.noise_px, slipped=self.slipped,
                    eye_positions=[{e: np.asarray(p).tolist() for e, p in s.items()} for s in self.eye_positions],
                    screens={e: {k: (np.asarray(v).tolist() if k != "distance" else float(v)) for k, v in c.items()}
                             for e, c in self.screens.items()})

    def write(self, path) -> Path:
        p = Path(path)
        p.write_text(json.dumps(self.to_dict(), indent=1))
        return p


def display_screen(rng, eye_position, *, image_size=(1280, 1024), distance_range=(1.0, 3.0),
                   fov_deg_range=(30.0, 40.0), off_axis_deg: float = 4.0, tilt_deg: float = 3.0,
                   side: float = 0.0) -> dict:
    """A virtual screen (corners lower_left, lower_right, upper_left; ``distance``) in front of ``eye_position``.

    ``side`` (−1 left eye, +1 right eye, 0 mono) shifts the screen's centre
    outwards by up to ``off_axis_deg`` (a headset eye sees further to its own side).
    """
    rng = _rng(rng)
    W, H = image_size
    e = np.asarray(eye_position, dtype=np.float64)
    D = rng.uniform(*distance_range)
    fov = np.deg2rad(rng.uniform(*fov_deg_range))
    width = 2 * D * np.tan(fov / 2)
    height = width * H / W
    yaw = side * rng.uniform(0.3, 1.0) * off_axis_deg + rng.uniform(-1, 1)
    pitch = rng.uniform(-off_axis_deg, off_axis_deg / 2)       # a little further down than up
    centre_dir = np.array([np.tan(np.deg2rad(yaw)), np.tan(np.deg2rad(pitch)), -1.0])
    centre = e + D * centre_dir
    R = _rot([0, 1, 0], rng.uniform(-tilt_deg, tilt_deg)) @ _rot([1, 0, 0], rng.uniform(-tilt_deg, tilt_deg)) \
        @ _rot([0, 0, 1], rng.uniform(-tilt_deg, tilt_deg) / 3)
    vr, vu = R[:, 0], R[:, 1]
    ll = centre - vr * width / 2 - vu * height / 2
    return dict(lower_left=ll, lower_right=ll + vr * width, upper_left=ll + vu * height,
                distance=float(-(ll - e) @ R[:, 2]))


def alignment_sessions(seed: int = 0, *, n_sessions: int = 10, n_alignments: int = 20, stereo: bool = True,
                       image_size=(1280, 1024), ipd_range=(0.055, 0.075), distance_range=(1.0, 3.0),
                       fov_deg_range=(30.0, 40.0), shift_range_m=(0.003, 0.010), slip_every: int = 5,
                       slip_deg: float = 1.0, depth_range=(0.15, 2.0), noise_px_range=(2.0, 5.0),
                       tail_dof: float | None = 3.0, pixel_convention: str = "opencv",
                       margin: float = 0.05, tilt_deg: float = 3.0, shifts=None) -> DisplaySessions:
    """Seeded alignment sessions of one wearer and one headset (see the module docstring).

    ``tail_dof=None`` gives Gaussian noise; ``noise_px_range=(0, 0)`` none.
    ``pixel_convention`` "lavalle" writes the pixels with the bottom-left origin.
    ``tilt_deg`` bounds the screens' tilt; ``shifts`` (n_sessions, 3), head frame,
    metres, replaces the random eye shifts of the wearings.
    """
    pixel_convention = check_pixel_convention(pixel_convention)
    if tail_dof is not None and not tail_dof > 2:
        raise ValueError(f"argument `tail_dof` must exceed 2 (a finite standard deviation), got {tail_dof!r}.")
    if n_sessions < 1 or n_alignments < 1:
        raise ValueError("arguments `n_sessions` and `n_alignments` must be at least 1.")
    rng = np.random.default_rng(seed)              # the headset, the wearer and the wearings
    rng_a = np.random.default_rng([seed, 1])      # the alignments: the truth does not depend on their number
    W, H = image_size
    ipd = float(rng.uniform(*ipd_range)) if stereo else None
    nominal = {"left": np.array([-ipd / 2, 0.0, 0.0]), "right": np.array([ipd / 2, 0.0, 0.0])} if stereo \
        else {"mono": np.zeros(3)}
    if shifts is not None:
        shifts = np.asarray(shifts, dtype=np.float64)
        if shifts.shape != (n_sessions, 3):
            raise ValueError(f"argument `shifts` must have shape ({n_sessions}, 3), got {shifts.shape}.")
    screens = {eye: display_screen(rng, e, image_size=image_size, distance_range=distance_range,
                                   fov_deg_range=fov_deg_range, tilt_deg=tilt_deg,
                                   side={"left": -1.0, "right": 1.0, "mono": 0.0}[eye])
               for eye, e in nominal.items()}
    pivot = np.array([0.0, 0.08, -0.02])       # on the forehead, where the headset rests
    sessions, truth_px, eyes_pos, noise, slipped = [], [], [], [], []
    for i in range(n_sessions):
        d = rng.normal(size=3)
        shift = d / np.linalg.norm(d) * rng.uniform(*shift_range_m)
        if shifts is not None:
            shift = shifts[i]
        slip = slip_every > 0 and i % slip_every == slip_every - 1
        R_slip = _rot(rng.normal(size=3), slip_deg) if slip else np.eye(3)
        sigma = float(rng.uniform(*noise_px_range))
        s, tp, ep = {}, {}, {}
        for eye, e_nom in nominal.items():
            e = pivot + R_slip @ (e_nom + shift - pivot)
            T, fr = screen_eye(screens[eye], e, image_size)
            # Pixels spread over the screen, depths along the eye's axis: the point under the pixel at that depth.
            uv = rng_a.uniform([margin * W, margin * H], [(1 - margin) * W, (1 - margin) * H], (n_alignments, 2))
            depth = rng_a.uniform(*depth_range, n_alignments)
            K = np.asarray(camfit.frustum_to_intrinsics(fr, image_size))
            ray_cv = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1],
                                      np.ones(n_alignments)])
            p_eye = (ray_cv * np.array([1.0, -1.0, -1.0])) * depth[:, None]   # OpenCV axes → the eye's (F)
            X = (p_eye - T[:3, 3]) @ T[:3, :3]                                  # eye → head: Rᵀ(p − t)
            px = _pixels(X, T, fr, image_size)
            if tail_dof is None:
                err = rng_a.normal(size=(n_alignments, 2))
            else:   # Student-t scaled to standard deviation 1 (tail_dof > 2)
                err = rng_a.standard_t(tail_dof, size=(n_alignments, 2)) / np.sqrt(tail_dof / (tail_dof - 2))
            obs = px + sigma * err
            if pixel_convention == "lavalle":
                obs = np.asarray(camfit.camera.opencv_to_seed_pixels(obs, image_size))
                px = np.asarray(camfit.camera.opencv_to_seed_pixels(px, image_size))
            s[eye] = {"points": X, "pixels": obs}
            tp[eye], ep[eye] = px, e
        sessions.append(s)
        truth_px.append(tp)
        eyes_pos.append(ep)
        noise.append(sigma)
        slipped.append(bool(slip))
    return DisplaySessions(tuple(image_size), pixel_convention, sessions, truth_px, eyes_pos, ipd, screens,
                           noise, slipped)
