"""Figures of docs/calibration.md: self-calibration of the perturbed 40-camera rig, paired calibration.

Usage::

    python benchmarks/calibration_figures.py [--seconds 20] [--frame-step 30] [--seed 0] [--json OUT.json]

1. Self-calibration: the document rig (``configs/rigs/document_40.yaml``) with every camera but the
   reference block 0–3 perturbed by N(0, 2 mm) per centre coordinate, N(0, 2 mrad) per rotation axis and
   N(0, 1 %) focal length; a ``clean`` take of the plate (0.1 px reading noise) of ``--seconds``; the
   bundle adjustment over every ``--frame-step``-th frame with cameras 0–3 fixed (the gauge). Reported:
   the share of recovered parameters (per camera the centre's two observable components, three rotation
   angles, f, u0) within 3× their reported std of the truth; the baseline tracker's position RMSE over the
   whole take with the true, the perturbed and the calibrated rig; the time to calibrate.
2. Paired calibration: the three sensors of ``configs/rigs/optotrak_bar.yaml`` as projective sensors with
   distortion (k1 = 2e-3, curve = −3e-3 about centre 1024, scale 1024), two trials of 4 markers moving
   through the volume, 0.1 px noise; fitted (DLT + robust Gauss–Newton with k1 and curve, the reference
   centre/scale given) on the first trial, its matrix and distortion against the truth in units of the
   reported std, and the 3D error of the second trial's markers triangulated with the fit; the time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gtsam
import numpy as np

from graphmocap.calib.bundle import self_calibrate
from graphmocap.calib.paired import PairedTrial, calibrate_paired, fit_sensor, triangulate
from graphmocap.core.model import LinearCamera, Rig
from graphmocap.core.projective import ProjectiveCamera, normalise_matrix
from graphmocap.io.scenario import load_scenario
from graphmocap.io.schema import read_bodies, read_rig
from graphmocap.sim.scenario import synthetic_take
from graphmocap.tools.calibrate import initial_poses, take_with_rig

REPO = Path(__file__).resolve().parents[1]
FIXED = (0, 1, 2, 3)


def perturb(rig: Rig, rng: np.random.Generator) -> Rig:
    cams = []
    for c in rig.cameras:
        if c.id in FIXED:
            cams.append(c)
            continue
        dR = gtsam.Rot3.Expmap(rng.normal(0, 2e-3, 3)).matrix()  # 2 mrad per axis
        cams.append(
            LinearCamera(
                c.id,
                c.position + rng.normal(0, 2e-3, 3),  # 2 mm per coordinate
                c.rotation @ dR,
                c.focal_length_px * (1 + 0.01 * rng.normal()),  # 1 % focal length
                c.principal_point_px,
                c.pixels,
                c.noise_px,
                c.max_range_m,
            )
        )
    return Rig(tuple(cams))


def tracking_rmse(take, rig: Rig) -> float:
    tk = take_with_rig(take, rig)
    from graphmocap.tools.track import run_method

    res = run_method(tk, "baseline")
    name = take.bodies[0].name
    tr = res.tracks[name]
    ok = tr.valid & np.all(np.isfinite(take.truth[name]), axis=1)
    d = tr.position[ok] - take.truth[name][ok, :3]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def self_calibration_figures(seconds: float, frame_step: int, seed: int) -> dict:
    sc = load_scenario(REPO / "configs" / "scenarios" / "clean.yaml")
    sc["duration_s"] = seconds
    rig, _ = read_rig(REPO / "configs" / "rigs" / "document_40.yaml")
    bodies = read_bodies(REPO / "configs" / "bodies" / "plate_6.yaml")
    take = synthetic_take(sc, rig, bodies, seed=seed)
    pert = perturb(rig, np.random.default_rng(seed + 100))
    t0 = time.perf_counter()
    tk = take_with_rig(take, pert)
    name = take.bodies[0].name
    poses = initial_poses(tk, name)
    t1 = time.perf_counter()
    res = self_calibrate(tk, pert, tk.body(name), poses, fix=FIXED, frame_step=frame_step)
    t2 = time.perf_counter()
    z = []  # (error / std) of every recovered parameter
    for c0, c1, bc in zip(rig.cameras, res.rig.cameras, res.cameras, strict=True):
        if not bc.refined:
            continue
        R0 = c0.rotation
        dc = R0.T @ (c1.position - c0.position)  # camera frame; y (along the focal line) is not observable
        dr = gtsam.Rot3.Logmap(gtsam.Rot3(R0.T @ c1.rotation))
        z += [dr[0] / bc.std_pose[0], dr[1] / bc.std_pose[1], dr[2] / bc.std_pose[2]]
        z += [dc[0] / bc.std_pose[3], dc[2] / bc.std_pose[5]]
        z += [(c1.focal_length_px - c0.focal_length_px) / bc.std_intrinsics[0]]
        z += [(c1.principal_point_px - c0.principal_point_px) / bc.std_intrinsics[1]]
    z = np.abs(np.asarray(z))
    refined = [c for c in res.cameras if c.refined]
    out = {
        "frames_take": take.n_frames,
        "frames_used": res.frames_used,
        "cameras_refined": len(refined),
        "parameters": int(z.size),
        "within_3_std": float(np.mean(z <= 3.0)),
        "within_1_std": float(np.mean(z <= 1.0)),
        "max_error_over_std": float(np.max(z)),
        "median_std_position_mm": float(np.median([c.std_pose[[3, 5]] for c in refined]) * 1e3),
        "median_std_rotation_mrad": float(np.median([c.std_pose[:3] for c in refined]) * 1e3),
        "median_std_f_px": float(np.median([c.std_intrinsics[0] for c in refined])),
        "median_std_u0_px": float(np.median([c.std_intrinsics[1] for c in refined])),
        "plane_rms_before_mm": float(np.sqrt(np.mean([c.rms_before**2 for c in refined])) * 1e3),
        "plane_rms_after_mm": float(np.sqrt(np.mean([c.rms_after**2 for c in refined])) * 1e3),
        "seconds_initial_track": t1 - t0,
        "seconds_bundle": t2 - t1,
        "iterations": res.iterations,
        "warnings": res.warnings,
    }
    out["rmse_true_rig_mm"] = tracking_rmse(take, rig) * 1e3
    out["rmse_perturbed_rig_mm"] = tracking_rmse(take, pert) * 1e3
    out["rmse_calibrated_rig_mm"] = tracking_rmse(take, res.rig) * 1e3
    out["rmse_ratio_calibrated_over_true"] = out["rmse_calibrated_rig_mm"] / out["rmse_true_rig_mm"]
    return out


DIST = {"center": 1024.0, "scale": 1024.0, "k1": 2e-3, "curve": -3e-3}


def paired_figures(seed: int, frames: int = 500, markers: int = 4) -> dict:
    rig, _ = read_rig(REPO / "configs" / "rigs" / "optotrak_bar.yaml")
    cams = [ProjectiveCamera.from_linear(c, DIST) for c in rig.cameras]
    rng = np.random.default_rng(seed)
    trials = []
    for _ in range(2):
        P = rng.uniform([-0.5, 2.0, 0.5], [0.5, 3.0, 1.5], (frames, markers, 3))
        R = np.full((frames, markers, len(cams)), np.nan)
        for s, c in enumerate(cams):
            u, vis = c.reading_of(P.reshape(-1, 3))
            u = u + 0.1 * rng.standard_normal(u.shape)  # 0.1 px
            R[:, :, s] = np.where(vis, u, np.nan).reshape(frames, markers)
        trials.append(PairedTrial(R, P))
    t0 = time.perf_counter()
    fits = []
    for s, c in enumerate(cams):
        X = trials[0].points.reshape(-1, 3)
        u = trials[0].readings[:, :, s].reshape(-1)
        ok = np.isfinite(u)
        fits.append(fit_sensor(c.id, X[ok], u[ok], distortion=("k1", "curve"), reference=DIST))
    t1 = time.perf_counter()
    zP, zd = [], []
    for c, f in zip(cams, fits, strict=True):
        Pt = normalise_matrix(c.matrix, trials[0].points.reshape(-1, 3))
        zP += list(np.abs((f.camera.matrix - Pt) / np.where(f.matrix_std > 0, f.matrix_std, np.inf)).reshape(-1))
        zd += [abs(f.camera.distortion[k] - DIST[k]) / f.distortion_std[k] for k in ("k1", "curve")]
    errs = []
    for f_ in range(frames):
        for m in range(markers):
            X = triangulate([f.camera for f in fits], trials[1].readings[f_, m])
            if np.all(np.isfinite(X)):
                errs.append(np.linalg.norm(X - trials[1].points[f_, m]))
    errs = np.asarray(errs)
    t2 = time.perf_counter()
    cal = calibrate_paired(trials, [c.id for c in cams], distortion=("k1", "curve"))
    return {
        "pairs_per_sensor": [f.pairs for f in fits],
        "rms_px": [f.rms for f in fits],
        "matrix_within_3_std": float(np.mean(np.asarray(zP) <= 3.0)),
        "matrix_max_error_over_std": float(np.max(zP)),
        "distortion_error_over_std": [float(v) for v in zd],
        "k1": [f.camera.distortion["k1"] for f in fits],
        "k1_std": [f.distortion_std["k1"] for f in fits],
        "curve": [f.camera.distortion["curve"] for f in fits],
        "curve_std": [f.distortion_std["curve"] for f in fits],
        "heldout_points": int(errs.size),
        "heldout_3d_rms_mm": float(np.sqrt(np.mean(errs**2)) * 1e3),
        "heldout_3d_max_mm": float(np.max(errs) * 1e3),
        "seconds_fit_3_sensors": t1 - t0,
        "seconds_heldout_check": t2 - t1,
        "cli_path_heldout_3d_rms_mm": cal.holdout["rms_m"] * 1e3,
        "cli_path_seconds": cal.seconds,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--frame-step", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="also write the figures to this file")
    ap.add_argument("--skip-self", action="store_true", help="only the paired figures")
    args = ap.parse_args()
    out = {"paired": paired_figures(args.seed)}
    print(json.dumps({"paired": out["paired"]}, indent=1))
    if not args.skip_self:
        out["self_calibration"] = self_calibration_figures(args.seconds, args.frame_step, args.seed)
        print(json.dumps({"self_calibration": out["self_calibration"]}, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1), encoding="utf-8")


if __name__ == "__main__":
    main()
