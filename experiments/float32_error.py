"""float32 against float64 (issue 15, BENCHMARKS.md): fit_pose_batch on 10^4 problems (50 points, 0.5 px noise) and
OpenCV's stereo sample; prints the largest differences."""
import json
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
import camfit
from camfit.bench import pose_problems
from camfit.bench._bench import stereo_corners_default
pts, pix, T, K = pose_problems(10000, 50, 0.5, seed=0)
r64 = camfit.fit_pose_batch(pts, pix, K)
r32 = camfit.fit_pose_batch(jnp.asarray(pts, jnp.float32), jnp.asarray(pix, jnp.float32), jnp.asarray(K, jnp.float32))
R64 = np.asarray(r64.T_eye_world)[:, :3, :3]; R32 = np.asarray(r32.T_eye_world, np.float64)[:, :3, :3]
ang = np.degrees(np.asarray(camfit.geometry.rotation_angle(R64, R32)))
p64, p32 = np.asarray(r64.position), np.asarray(r32.position, np.float64)
dist = np.linalg.norm(p64 - pts.mean(1), axis=1)
out = {"pose_B": 10000, "pose_N": 50, "converged32": float(np.mean(np.asarray(r32.converged))),
       "max_rotation_diff_deg": float(ang.max()), "median_rotation_diff_deg": float(np.median(ang)),
       "max_position_diff_m": float(np.abs(p64 - p32).max()),
       "max_position_diff_over_distance": float((np.linalg.norm(p64 - p32, axis=1) / dist).max()),
       "max_rms_px_diff": float(np.abs(np.asarray(r64.rms_px) - np.asarray(r32.rms_px, np.float64)).max())}
obj, size, views = camfit.load_stored_corners(stereo_corners_default())
names = sorted(set(views["left"]) & set(views["right"]))
L = np.stack([views["left"][v] for v in names]); R = np.stack([views["right"][v] for v in names])
s64 = camfit.calib.calibrate_stereo(obj, L, R, size)
s32 = camfit.calib.calibrate_stereo(obj, L, R, size, dtype=np.float32)
out.update({"stereo_converged32": bool(s32.converged),
            "stereo_max_K_diff_px": float(max(np.abs(np.asarray(s64.K_left) - np.asarray(s32.K_left)).max(),
                                              np.abs(np.asarray(s64.K_right) - np.asarray(s32.K_right)).max())),
            "stereo_max_dist_diff": float(max(np.abs(np.asarray(s64.dist_left) - np.asarray(s32.dist_left)).max(),
                                              np.abs(np.asarray(s64.dist_right) - np.asarray(s32.dist_right)).max())),
            "stereo_T_diff": float(np.abs(np.asarray(s64.T) - np.asarray(s32.T)).max()),
            "stereo_rms_diff_px": float(abs(float(s64.rms_px) - float(s32.rms_px))),
            "stereo_sigma_K_px": float(np.asarray(s64.stddev_left)[:4].max())})
print(json.dumps(out, indent=1))
