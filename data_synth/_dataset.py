"""Seeded synthetic datasets: a PROBLEM.json for ``camfit fit`` and its ground truth, TRUTH.json.

``generate(kind, seed, **options)`` draws everything from one
``numpy.random.default_rng(seed)`` in a fixed order and projects with
camfit's own chain (``camfit.project``, ``camfit.eye_to_opencv``), in float64
whatever the caller's JAX setting: the same seed and options give the same
bytes of JSON. A ``Dataset`` holds the two documents and the same content as
NumPy arrays; ``Dataset.write(dir)`` and ``load(dir)`` go to and from disk.

Kinds:

- ``stereo-rig``: a headset (IPD, mirrored asymmetric frusta) at a random pose,
  random points in the view of both eyes;
- ``mono``: one camera and random points;
- ``calibration-board``: a chessboard seen from ``n_poses`` views (a
  multi-view calibration sequence), by a headset or (``eyes="mono"``) a camera;
- ``mesh``: the vertices of a closed mesh (icosphere, torus, cube) that face the
  eye, from one or more views.

TRUTH.json is written in RESULT.json's terms (docs/formats.md), so a result
and its truth compare field by field: ``ipd``, ``rig_poses`` (the cyclopean
eye), ``eyes.<eye>.fov``/``frustum``/``opencv`` {K, dist, poses [rvec, tvec,
position, quaternion_wxyz]}, ``stereo_opencv`` {R, T} and ``parameters`` (the
fitter's names for the positions, IPD, frustum tangents and near/far; the
rotation increments have no truth value and are left out). Its
``observations`` line up with PROBLEM.json's and flag each row
(``outlier``, ``outside``), with the noise-free ``pixels_true``; ``dropped``
lists the points each image could not see.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import jax
import numpy as np

import camfit
from camfit.camera._pixels import check_pixel_convention, flip_pixels

from . import _noise, _rigs, _scenes

KINDS = ("stereo-rig", "mono", "calibration-board", "mesh")
EYE_WHICH = {"left": "left", "right": "right", "mono": "cyclopean"}
_TAN = ("tan_left", "tan_right", "tan_down", "tan_up")


@dataclasses.dataclass(frozen=True)
class SynthOptions:
    """What a dataset looks like (defaults depend on the kind where marked None).

    - ``n_points``: scene points (stereo-rig/mono: 60; the board has rows·cols
      corners; the mesh its vertices);
    - ``n_poses``: rig poses (1; calibration-board: 8);
    - ``image_size``: (W, H) pixels per eye (headset: 1440 × 1600; mono: 1280 × 960);
    - ``pixel_sigma`` px of Gaussian noise; ``outlier_fraction`` of observations
      replaced by uniform pixels; ``outside_fraction``/``behind_fraction`` of
      extra points placed outside the view / behind the eye (flagged, then
      dropped, or kept when ``keep_outside`` and in front);
    - ``depth``: also observe NDC z (``ndc_z``) with noise ``depth_sigma``;
    - ``ipd`` (metres; drawn from the adult range when None), ``pitch_deg``
      of the first rig pose (drawn when None: yaw, pitch anywhere incl. ±90°);
    - ``eyes``: "stereo" or "mono" (kind default); ``frustum``: "per_eye"
      (mirrored, like a headset) or "shared" (one frustum, the seed's rig);
      ``stereo``: the model written to PROBLEM.json, "ipd" or "free";
    - ``board`` (rows, cols) of inner corners, ``square`` metres; ``mesh``
      shape and ``mesh_size`` (radius, metres);
    - ``near``, ``far``: the true planes (f < n < 0); ``depth_range`` of the
      random points (metres in front of the eye); ``pixel_convention`` of
      PROBLEM.json ("opencv" or "lavalle", the book's bottom-left origin).
    """

    n_points: int | None = None
    n_poses: int | None = None
    image_size: tuple | None = None
    pixel_sigma: float = 0.5
    outlier_fraction: float = 0.0
    outside_fraction: float = 0.0
    behind_fraction: float = 0.0
    keep_outside: bool = False
    depth: bool = False
    depth_sigma: float = 1e-4
    ipd: float | None = None
    pitch_deg: float | None = None
    eyes: str | None = None
    frustum: str = "per_eye"
    stereo: str = "ipd"
    board: tuple = (6, 9)
    square: float = 0.05
    mesh: str = "icosphere"
    mesh_size: float = 0.3
    near: float = -0.1
    far: float = -100.0
    depth_range: tuple = (0.5, 4.0)
    pixel_convention: str = "opencv"

    def resolved(self, kind: str) -> SynthOptions:
        if kind not in KINDS:
            raise ValueError(f"argument `kind` must be one of {', '.join(KINDS)}, got {kind!r}.")
        eyes = self.eyes or ("mono" if kind == "mono" else "stereo")
        if eyes not in ("stereo", "mono") or (kind == "mono" and eyes != "mono"):
            raise ValueError(f"argument `eyes` must be 'stereo' or 'mono' ('mono' for kind mono), got {eyes!r}.")
        size = self.image_size or ((1280, 960) if eyes == "mono" else (1440, 1600))
        W, H = (int(v) for v in size)
        if W <= 0 or H <= 0 or (W, H) != tuple(size):
            raise ValueError(f"argument `image_size` must be two positive integers, got {size!r}.")
        n_poses = self.n_poses if self.n_poses is not None else (8 if kind == "calibration-board" else 1)
        n_points = self.n_points if self.n_points is not None else 60
        for name, v, lo in (("n_poses", n_poses, 1), ("n_points", n_points, 1)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"argument `{name}` must be an integer ≥ {lo}, got {v!r}.")
        if self.frustum not in ("per_eye", "shared"):
            raise ValueError(f"argument `frustum` must be 'per_eye' or 'shared', got {self.frustum!r}.")
        if self.stereo not in ("ipd", "free"):
            raise ValueError(f"argument `stereo` must be 'ipd' or 'free', got {self.stereo!r}.")
        convention = check_pixel_convention(self.pixel_convention)
        for name in ("outlier_fraction", "outside_fraction", "behind_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"argument `{name}` must lie in [0, 1], got {getattr(self, name)}.")
        if not (self.pixel_sigma >= 0 and self.depth_sigma >= 0):
            raise ValueError("arguments `pixel_sigma` and `depth_sigma` must be non-negative.")
        if not (self.far < self.near < 0):
            raise ValueError(f"arguments `near` and `far` must satisfy far < near < 0, got {self.near}, {self.far}.")
        rows, cols = (int(v) for v in self.board)
        return dataclasses.replace(self, eyes=eyes, image_size=(W, H), n_poses=int(n_poses),
                                   n_points=int(n_points), board=(rows, cols), pixel_convention=convention)


def _plain(x):
    """NumPy → JSON-ready Python values (floats stay exact: json writes repr)."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    return x


def _scene(kind: str, o: SynthOptions, rng, rig: _rigs.Rig, pose0: _rigs.RigPose):
    """(points (N, 3), poses, scene record, per-point-pose visibility hook or None)."""
    T0 = pose0.T_world_eye
    R0 = T0[:3, :3]
    view0 = -R0[:, 2]
    d0, d1 = o.depth_range
    if kind in ("stereo-rig", "mono"):
        if o.n_poses == 1:
            pts = _scenes.random_points(rng, o.n_points, _rigs.view_tangents(rig), o.depth_range, T0)
            return pts, [pose0], {"kind": "random_points"}, None
        dist = float(np.sqrt(d0 * d1))
        target = pose0.position + dist * view0
        r = 0.25 * dist
        pts = target + rng.uniform(-r, r, (o.n_points, 3))
        poses = _rigs.orbit_poses(rng, o.n_poses, target, R0, distance_range=(0.9 * dist, 1.3 * dist),
                                  max_tilt_deg=25.0, max_roll_deg=20.0, jitter=0.3 * r)
        return pts, poses, {"kind": "random_points", "target": target}, None
    if kind == "calibration-board":
        rows, cols = o.board
        size = max(rows, cols) * o.square
        dist = 1.3 * size
        centre = pose0.position + dist * view0
        T_wb = np.eye(4)
        T_wb[:3, :3], T_wb[:3, 3] = R0, centre
        pts = _scenes.chessboard_corners(rows, cols, o.square, T_wb)
        poses = _rigs.orbit_poses(rng, o.n_poses, centre, R0, distance_range=(0.9 * dist, 1.6 * dist),
                                  max_tilt_deg=35.0, max_roll_deg=25.0, jitter=0.15 * size)
        rec = {"kind": "chessboard", "rows": rows, "cols": cols, "square": o.square, "T_world_board": T_wb}
        return pts, poses, rec, None
    # mesh
    dist = max(1.5, 5 * o.mesh_size)
    target = pose0.position + dist * view0
    q = _rigs.random_orientation(rng, roll_deg=180.0)
    T_wm = np.eye(4)
    T_wm[:3, :3] = _rigs.RigPose(np.zeros(3), q).R_world_eye
    T_wm[:3, 3] = target
    pts, tris = _scenes.mesh_vertices(o.mesh, o.mesh_size, T_wm)
    poses = [pose0] if o.n_poses == 1 else _rigs.orbit_poses(
        rng, o.n_poses, target, R0, distance_range=(0.8 * dist, 1.2 * dist), max_tilt_deg=40.0,
        max_roll_deg=20.0)
    rec = {"kind": "mesh", "shape": o.mesh, "size": o.mesh_size, "T_world_model": T_wm, "triangles": tris}

    def facing(eye_centre):
        return _scenes.front_facing_vertices(pts, tris, eye_centre)

    return pts, poses, rec, facing


@functools.lru_cache(maxsize=None)
def _jit_project(image_size: tuple, which: str, stereo: bool):
    def f(points, T, frustum, ipd):
        return camfit.project(points, T, frustum, image_size, ipd=ipd if stereo else None, which=which)

    return jax.jit(f)


def _project(points, T_eye_world, frustum, image_size, ipd, which):
    """camfit.project, jitted, on points padded to a power-of-two count (one compile per bucket, not per N)."""
    n = len(points)
    size = max(64, 1 << (n - 1).bit_length())
    padded = np.zeros((size, 3))
    padded[:n] = points
    pr = _jit_project(tuple(image_size), which, ipd is not None)(
        padded, np.asarray(T_eye_world, np.float64), np.asarray(frustum, np.float64),
        np.float64(0.0 if ipd is None else ipd))
    return type(pr)(*(np.asarray(x)[:n] for x in pr))


def _eye_centre(pose: _rigs.RigPose, rig: _rigs.Rig, eye: str) -> np.ndarray:
    if eye == "mono":
        return np.asarray(pose.position, np.float64)
    s = -0.5 if eye == "left" else 0.5
    return pose.position + s * rig.ipd * pose.R_world_eye[:, 0]


def _generate(kind: str, seed: int, o: SynthOptions) -> tuple[dict, dict]:
    rng = np.random.default_rng(seed)
    W, H = o.image_size
    rig = _rigs.make_rig(rng, stereo=o.eyes == "stereo", ipd=o.ipd, shared_frustum=o.frustum == "shared",
                         near=o.near, far=o.far)
    pose0 = _rigs.random_rig_pose(rng, pitch_deg=o.pitch_deg)
    pts, poses, scene, facing = _scene(kind, o, rng, rig, pose0)
    n_scene = len(pts)
    extra = []
    for where, frac in (("outside", o.outside_fraction), ("behind", o.behind_fraction)):
        k = int(round(frac * n_scene))
        if k:
            p_eye = _noise.stray_points(rng, k, _rigs.view_tangents(rig, 1.0, union=True), o.depth_range,
                                        where)
            T0 = poses[0].T_world_eye
            extra.append(p_eye @ T0[:3, :3].T + T0[:3, 3])
    if extra:
        pts = np.concatenate([pts] + extra)
    images, dropped = [], []
    for k, pose in enumerate(poses):
        T = pose.T_eye_world
        for eye in rig.eyes:
            pr = _project(pts, T, rig.frusta[eye], (W, H), rig.ipd if rig.stereo else None, EYE_WHICH[eye])
            fl = _noise.visibility_flags(pr)
            visible = fl["visible"].copy()
            if facing is not None:
                hidden = np.zeros(len(pts), bool)
                hidden[:n_scene] = ~facing(_eye_centre(pose, rig, eye))  # stray points are never hidden
                visible &= ~hidden
            else:
                hidden = np.zeros(len(pts), bool)
            keep = visible | (fl["outside"] & o.keep_outside & ~hidden)
            idx = np.nonzero(keep)[0]
            i_img = len(images)
            for reason, m in (("behind", fl["behind"]), ("outside", fl["outside"] & ~keep),
                              ("hidden", hidden & ~fl["behind"] & ~fl["outside"])):
                if np.any(m):
                    dropped.append({"image": i_img, "eye": eye, "rig_pose": k, "reason": reason,
                                    "point_index": np.nonzero(m)[0]})
            if len(idx) == 0:
                raise ValueError(f"rig pose {k} of seed {seed} leaves the {eye} eye without a visible point; "
                                 "use other options or another seed.")
            images.append({"eye": eye, "rig_pose": k, "point_index": idx,
                           "pixels_true": np.asarray(pr.pixels)[idx],
                           "ndc_z_true": np.asarray(pr.ndc)[idx, 2],
                           "outside": fl["outside"][idx]})
    # Noise, in a fixed order: pixel noise per image, then outliers over all rows, then depth noise.
    for im in images:
        im["pixels"] = _noise.add_pixel_noise(rng, im["pixels_true"], o.pixel_sigma)
    allpix = np.concatenate([im["pixels"] for im in images])
    allpix, out_mask = _noise.add_outliers(rng, allpix, o.outlier_fraction, (W, H))
    start = 0
    for im in images:
        n = len(im["point_index"])
        im["pixels"], im["outlier"] = allpix[start:start + n], out_mask[start:start + n]
        start += n
        if o.depth:
            im["ndc_z"] = im["ndc_z_true"] + rng.normal(0.0, 1.0, n) * o.depth_sigma
    return _documents(kind, seed, o, rig, poses, pts, scene, images, dropped)


def _eye_entry(rig, eye, poses, W, H) -> dict:
    fr = np.asarray(rig.frusta[eye], np.float64)
    fov = np.asarray(camfit.camera.frustum_to_fov(fr))
    entry_poses, K = [], None
    for pose in poses:
        cam = camfit.eye_to_opencv(pose.T_eye_world, fr, (W, H), ipd=rig.ipd if rig.stereo else None,
                                   which=EYE_WHICH[eye])
        K = np.asarray(cam.K)
        entry_poses.append({"rvec": np.asarray(cam.rvec), "tvec": np.asarray(cam.tvec),
                            "position": _eye_centre(pose, rig, eye),
                            "quaternion_wxyz": np.asarray(pose.quaternion_wxyz)})
    return {"fov": dict(zip(camfit.camera.FOV_FIELDS, fov.tolist())),
            "frustum": dict(zip(camfit.camera.FRUSTUM_FIELDS, fr.tolist())),
            "opencv": {"K": K, "dist": [0.0] * 5, "poses": entry_poses}}


def _documents(kind, seed, o, rig, poses, pts, scene, images, dropped):
    W, H = o.image_size
    obs = []
    for im in images:
        px = im["pixels"]
        if o.pixel_convention == "lavalle":
            px = flip_pixels(px, H)
        ob = {"eye": im["eye"], "rig_pose": im["rig_pose"], "point_index": im["point_index"], "pixels": px}
        if o.depth:
            ob["ndc_z"] = im["ndc_z"]
        obs.append(ob)
    model = {} if not rig.stereo else {"stereo": o.stereo, "frustum": o.frustum}
    problem = {"image_size": [W, H], "pixel_convention": o.pixel_convention, "points": pts,
               "observations": obs, "model": model}
    eyes = {eye: _eye_entry(rig, eye, poses, W, H) for eye in rig.eyes}
    rig_poses = [{"position": p.position, "quaternion_wxyz": p.quaternion_wxyz,
                  "ypr_deg": np.rad2deg(np.array(p.ypr))} for p in poses]
    params = {}
    for k, p in enumerate(poses):
        c = _eye_centre(p, rig, "left") if (rig.stereo and o.stereo == "free") else p.position
        params.update({f"rig_pose[{k}].position.{a}": float(v) for a, v in zip("xyz", c)})
    if rig.stereo and o.stereo == "ipd":
        params["ipd"] = rig.ipd
    if rig.stereo and o.stereo == "free":
        params.update({f"stereo.translation.{a}": v for a, v in zip("xyz", (-rig.ipd, 0.0, 0.0))})
    groups = {"mono": "mono"} if not rig.stereo else (
        {"shared": "left"} if o.frustum == "shared" else {"left": "left", "right": "right"})
    for g, eye in groups.items():
        fr = np.asarray(rig.frusta[eye], np.float64)
        an = -fr[4]
        params.update({f"frustum.{g}.{n}": float(fr[i] / an) for i, n in enumerate(_TAN)})
        params[f"frustum.{g}.near"], params[f"frustum.{g}.far"] = float(fr[4]), float(fr[5])
    truth = {
        "generator": {"package": "data_synth", "kind": kind, "seed": int(seed),
                      "options": dataclasses.asdict(o), "camfit_version": camfit.__version__},
        "image_size": [W, H],
        "ipd": rig.ipd,
        "rig_poses": rig_poses,
        "eyes": eyes,
        "parameters": params,
        "noise": {"pixel_sigma": o.pixel_sigma, "outlier_fraction": o.outlier_fraction,
                  "depth_sigma": o.depth_sigma if o.depth else None},
        "scene": scene,
        "observations": [{"eye": im["eye"], "rig_pose": im["rig_pose"], "pixels_true": im["pixels_true"],
                          "ndc_z_true": im["ndc_z_true"], "outlier": im["outlier"], "outside": im["outside"]}
                         for im in images],
        "dropped": dropped,
    }
    if rig.stereo:
        L, R = eyes["left"]["opencv"]["poses"][0], eyes["right"]["opencv"]["poses"][0]
        Rl, Rr = (np.asarray(camfit.rotvec_to_matrix(np.asarray(x["rvec"]))) for x in (L, R))
        R_rl = Rr @ Rl.T
        truth["stereo_opencv"] = {"R": R_rl, "T": np.asarray(R["tvec"]) - R_rl @ np.asarray(L["tvec"])}
    return _plain(problem), _plain(truth)


@dataclasses.dataclass
class Dataset:
    """A synthetic dataset: the two documents and their content as NumPy arrays.

    Observations are flat rows (``obs_*``, length M), in PROBLEM.json's order:
    ``obs_image``, ``obs_eye`` ("left"/"right"/"mono"), ``obs_pose``,
    ``obs_point``; ``pixels`` (M, 2) as observed and ``pixels_true`` (M, 2)
    noise-free, both in OpenCV's convention whatever PROBLEM.json uses;
    ``ndc_z`` (M,) or None; flags ``outlier`` and ``outside`` (M,). Truth:
    ``rig_positions`` (P, 3), ``rig_quaternions`` (P, 4) (the cyclopean eye),
    ``ipd`` (None for mono), per eye ``frusta[eye]`` (6,), ``K[eye]`` (3, 3),
    ``rvecs[eye]``/``tvecs[eye]`` (P, 3).
    """

    problem: dict
    truth: dict | None
    points: np.ndarray
    image_size: tuple
    obs_image: np.ndarray
    obs_eye: np.ndarray
    obs_pose: np.ndarray
    obs_point: np.ndarray
    pixels: np.ndarray
    pixels_true: np.ndarray | None
    ndc_z: np.ndarray | None
    outlier: np.ndarray | None
    outside: np.ndarray | None
    rig_positions: np.ndarray | None = None
    rig_quaternions: np.ndarray | None = None
    ipd: float | None = None
    frusta: dict = dataclasses.field(default_factory=dict)
    K: dict = dataclasses.field(default_factory=dict)
    rvecs: dict = dataclasses.field(default_factory=dict)
    tvecs: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def from_documents(cls, problem: dict, truth: dict | None = None) -> Dataset:
        W, H = (int(v) for v in problem["image_size"])
        obs = problem["observations"]
        seed_px = check_pixel_convention(problem.get("pixel_convention", "opencv")) == "lavalle"

        def cat(key, ims, dtype=np.float64):
            return np.concatenate([np.asarray(im[key], dtype) for im in ims])

        pix = cat("pixels", obs).reshape(-1, 2)
        if seed_px:
            pix = flip_pixels(pix, H)
        n_per = [len(im["point_index"]) for im in obs]
        ds = cls(problem=problem, truth=truth, points=np.asarray(problem["points"], np.float64),
                 image_size=(W, H), obs_image=np.repeat(np.arange(len(obs)), n_per),
                 obs_eye=np.repeat(np.array([im["eye"] for im in obs]), n_per),
                 obs_pose=np.repeat(np.array([im.get("rig_pose", 0) for im in obs], int), n_per),
                 obs_point=cat("point_index", obs, np.int64), pixels=pix,
                 pixels_true=None, ndc_z=cat("ndc_z", obs) if all("ndc_z" in im for im in obs) else None,
                 outlier=None, outside=None)
        if truth is not None:
            tob = truth["observations"]
            ds.pixels_true = cat("pixels_true", tob).reshape(-1, 2)
            ds.outlier = cat("outlier", tob, bool)
            ds.outside = cat("outside", tob, bool)
            ds.rig_positions = np.array([p["position"] for p in truth["rig_poses"]], np.float64)
            ds.rig_quaternions = np.array([p["quaternion_wxyz"] for p in truth["rig_poses"]], np.float64)
            ds.ipd = truth.get("ipd")
            for eye, e in truth["eyes"].items():
                ds.frusta[eye] = np.array([e["frustum"][c] for c in camfit.camera.FRUSTUM_FIELDS], np.float64)
                ds.K[eye] = np.array(e["opencv"]["K"], np.float64)
                ds.rvecs[eye] = np.array([p["rvec"] for p in e["opencv"]["poses"]], np.float64)
                ds.tvecs[eye] = np.array([p["tvec"] for p in e["opencv"]["poses"]], np.float64)
        return ds

    @property
    def n_poses(self) -> int:
        return int(self.obs_pose.max()) + 1

    def T_eye_world(self, pose: int = 0) -> np.ndarray:
        """The true cyclopean T_eye (3.36) of a rig pose (needs the truth)."""
        return _rigs.RigPose(self.rig_positions[pose], self.rig_quaternions[pose]).T_eye_world

    def fit_problem(self):
        """(camfit.fit.FitProblem, camfit.FitModel) exactly as ``camfit fit`` reads PROBLEM.json."""
        from camfit.fit import problem_from_dict as parse_problem

        return parse_problem(self.problem)

    def write(self, directory) -> tuple[Path, Path | None]:
        """Write PROBLEM.json (and TRUTH.json when there is a truth) into ``directory``; returns the paths."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        p = d / "PROBLEM.json"
        p.write_text(json.dumps(self.problem, indent=1) + "\n")
        t = None
        if self.truth is not None:
            t = d / "TRUTH.json"
            t.write_text(json.dumps(self.truth, indent=1) + "\n")
        return p, t


def generate(kind: str, seed: int = 0, **options) -> Dataset:
    """A seeded dataset of ``kind`` (one of ``KINDS``); ``options`` are the fields of ``SynthOptions``."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"argument `seed` must be a non-negative integer, got {seed!r}.")
    try:
        o = SynthOptions(**options)
    except TypeError as err:
        bad = sorted(set(options) - {f.name for f in dataclasses.fields(SynthOptions)})
        raise ValueError(f"argument `{bad[0] if bad else options}` is not an option of data_synth.generate.") from err
    o = o.resolved(kind)
    with jax.enable_x64(True):
        problem, truth = _generate(kind, int(seed), o)
    return Dataset.from_documents(problem, truth)


def load(directory) -> Dataset:
    """Read PROBLEM.json (and TRUTH.json when present) from ``directory`` (or a PROBLEM.json path)."""
    d = Path(directory)
    p = d if d.is_file() else d / "PROBLEM.json"
    if not p.is_file():
        raise ValueError(f"argument `directory` holds no PROBLEM.json: {p} does not exist.")
    problem = json.loads(p.read_text())
    t = p.parent / "TRUTH.json"
    truth = json.loads(t.read_text()) if t.is_file() else None
    return Dataset.from_documents(problem, truth)
