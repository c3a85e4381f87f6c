"""Self-calibration: the camera-parameter factor's Jacobians, exact recovery from noise-free planes, degenerate takes."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import C, K, X

from graphmocap.calib.bundle import camera_from_params, camera_params, self_calibrate
from graphmocap.core.model import LinearCamera, Rig
from graphmocap.core.projective import ProjectiveCamera
from graphmocap.factors.camera_plane import CameraPlaneFrameFactor
from graphmocap.factors.kernels import weight
from graphmocap.io.scenario import load_scenario
from graphmocap.io.schema import read_bodies, read_rig
from graphmocap.sim.scenario import synthetic_take

REPO = Path(__file__).resolve().parents[1]


def _numerical_jacobians(factor: gtsam.CustomFactor, values: gtsam.Values, h: float = 1e-6) -> list[np.ndarray]:
    """Central differences on the manifold: ``(e(x ⊕ hδ) − e(x ⊕ −hδ)) / 2h`` per tangent direction."""
    out = []
    for key in factor.keys():
        try:
            x0 = values.atPose3(key)
            dim, step = 6, lambda d, x0=x0: x0.retract(d)
            put = values.update
        except RuntimeError:
            x0 = values.atVector(key)
            dim, step = x0.shape[0], lambda d, x0=x0: x0 + d
            put = values.update
        J = np.empty((factor.dim(), dim))
        for i in range(dim):
            d = np.zeros(dim)
            d[i] = h
            vp, vm = gtsam.Values(values), gtsam.Values(values)
            put_p = vp.update
            put_m = vm.update
            put_p(key, step(d))
            put_m(key, step(-d))
            J[:, i] = (factor.unwhitenedError(vp) - factor.unwhitenedError(vm)) / (2 * h)
        del put
        out.append(J)
    return out


def _analytic_jacobians(factor: gtsam.CustomFactor, values: gtsam.Values) -> list[np.ndarray]:
    lin = factor.linearize(values)
    A, _ = lin.jacobian()
    out, col = [], 0
    for key in factor.keys():
        dim = 6 if gtsam.Symbol(key).chr() in (ord("x"), ord("c")) else 2
        out.append(A[:, col : col + dim])
        col += dim
    return out


@pytest.mark.parametrize("where", ["generic", "on_axis", "robust_tail"])
def test_frame_factor_jacobians_match_central_differences(where):
    rng = np.random.default_rng(11)
    body = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.3, 3)), np.array([0.1, -0.2, 1.0]))
    cams = []
    for j in range(3):  # three cameras looking at the origin from ~2.5 m, the last two in one group (station)
        c = np.array([2.5 * np.cos(j), 2.5 * np.sin(j), 1.2])
        z = -c / np.linalg.norm(c)
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        cams.append(gtsam.Pose3(gtsam.Rot3(np.column_stack([x, np.cross(z, x), z])), c))
    groups = [cams[0], cams[1]]
    offsets = [gtsam.Pose3(), gtsam.Pose3(), cams[1].between(cams[2])]
    group_of = np.array([0, 1, 1])
    intr = np.array([[2900.0, 2048.0], [2800.0, 2000.0], [3000.0, 2100.0]])
    Xb = rng.normal(0, 0.1, (9, 3))
    cam = np.array([0, 1, 2, 0, 1, 2, 0, 1, 2])
    u = np.empty(9)
    for i in range(9):
        p = body.transformFrom(Xb[i])
        q = (groups[group_of[cam[i]]].compose(offsets[cam[i]])).transformTo(p)
        u[i] = intr[cam[i], 0] * q[0] / q[2] + intr[cam[i], 1]  # the true reading
        if where == "on_axis":
            u[i] = intr[cam[i], 1]  # a = 0: the plane through the optical axis
    u += rng.normal(0, 5.0, 9)  # readings off their planes: non-zero residuals
    sigma = np.full(9, 2e-2)
    kernel = "huber" if where == "robust_tail" else "none"
    f = CameraPlaneFrameFactor(
        X(0), Xb, u, sigma, cam, offsets, group_of, [C(0), C(1)], groups, [K(0), None, K(2)], intr, None, kernel, 1.3
    )
    values = gtsam.Values()
    values.insert(X(0), body)
    values.insert(C(0), groups[0].retract(rng.normal(0, 0.01, 6)))
    values.insert(C(1), groups[1].retract(rng.normal(0, 0.01, 6)))
    values.insert(K(0), intr[0] + [5.0, -3.0])
    values.insert(K(2), intr[2] + [-4.0, 2.0])
    assert list(f.keys()) == [X(0), C(0), C(1), K(0), K(2)]
    num = _numerical_jacobians(f, values)
    ana = _analytic_jacobians(f, values)
    plain = CameraPlaneFrameFactor(
        X(0), Xb, u, sigma, cam, offsets, group_of, [C(0), C(1)], groups, [K(0), None, K(2)], intr, None, "none"
    )
    z = np.asarray(plain.unwhitenedError(values))  # e/σ without the kernel
    # the robust weight is held constant in the analytic Jacobian (IRLS): compare the planes in the kernel's
    # quadratic part (weight 1) exactly; the tail's rows are the weighted ones, √w·J, checked against that
    inner = np.abs(z) <= 1.3 if where == "robust_tail" else np.ones(z.shape, bool)
    if where == "robust_tail":
        assert inner.any() and (~inner).any()  # planes on both sides of the Huber threshold
    sw = np.sqrt(weight(z, "huber", 1.3)) if where == "robust_tail" else np.ones(z.shape)
    num_plain = _numerical_jacobians(plain, values)
    for a, n, n0 in zip(ana, num, num_plain, strict=True):
        tol = 1e-5 * max(1.0, np.max(np.abs(n)))
        np.testing.assert_allclose(a[inner], n[inner], atol=tol, rtol=1e-5)
        np.testing.assert_allclose(a, sw[:, None] * n0, atol=tol, rtol=1e-5)  # √w(z)·∂(e/σ), w held constant


def test_camera_params_round_trip_pixel_and_projective():
    rig, _ = read_rig(REPO / "configs" / "rigs" / "optotrak_bar.yaml")
    pts = np.random.default_rng(1).uniform([-0.5, 2, 0.5], [0.5, 3, 1.5], (20, 3))
    for cam in rig.cameras:
        p = camera_params(cam)
        again = camera_from_params(cam, p)
        np.testing.assert_allclose(again.reading_of(pts)[0], cam.reading_of(pts)[0], atol=1e-9)
        pc = ProjectiveCamera.from_linear(cam)
        pp = camera_params(pc)
        assert pp.f == pytest.approx(cam.focal_length_px, rel=1e-12)
        assert pp.u0 == pytest.approx(cam.principal_point_px, rel=1e-12)
        np.testing.assert_allclose(camera_from_params(pc, pp).reading_of(pts)[0], cam.reading_of(pts)[0], atol=1e-8)


def _take(frames: int, scenario: str = "noise_free.yaml", motion: dict | None = None):
    sc = load_scenario(REPO / "configs" / "scenarios" / scenario)
    if motion is not None:
        sc["motion"] = motion
    rig, _ = read_rig(REPO / "configs" / "rigs" / "ring_12.yaml")
    bodies = read_bodies(REPO / "configs" / "bodies" / "plate_6.yaml")
    return synthetic_take(sc, rig, bodies, frames=frames), rig


def _perturb(rig: Rig, fixed: set[int], rng: np.random.Generator) -> Rig:
    cams = []
    for c in rig.cameras:
        if c.id in fixed:
            cams.append(c)
            continue
        dR = gtsam.Rot3.Expmap(rng.normal(0, 2e-3, 3)).matrix()
        cams.append(
            LinearCamera(
                c.id,
                c.position + rng.normal(0, 2e-3, 3),
                c.rotation @ dR,
                c.focal_length_px * (1 + 0.01 * rng.normal()),
                c.principal_point_px,
                c.pixels,
                c.noise_px,
                c.max_range_m,
            )
        )
    return Rig(tuple(cams))


#: a motion that sweeps much of the cameras' fields of view: the focal length–depth and principal
#: point–rotation trade-offs of a narrow view are then well determined (LM converges in a few iterations)
WIDE = {
    "type": "synthetic",
    "params": {
        "amplitude_m": [1.0, 1.0, 0.5],
        "freq_hz": [0.5, 0.9],
        "spin_turns_per_s": [0.5, 0.3],
        "wobble_deg": 40,
        "wobble_hz": 0.7,
    },
}


def test_bundle_adjustment_recovers_a_perturbed_rig_from_noise_free_planes():
    take, rig = _take(60, motion=WIDE)
    fixed = {0, 1, 2, 3}
    pert = _perturb(rig, fixed, np.random.default_rng(2))
    body = take.bodies[0]
    res = self_calibrate(
        take,
        pert,
        body,
        take.truth[body.name],
        fix=sorted(fixed),
        frame_step=2,
        q_rotation=None,
        q_translation=None,
        prior_focal_rel=None,
    )
    for c0, c1, bc in zip(rig.cameras, res.rig.cameras, res.cameras, strict=True):
        y = c0.rotation[:, 1]
        dc = c1.position - c0.position
        dc -= (dc @ y) * y  # the shift along the focal line is unobservable: compare the rest
        assert np.max(np.abs(dc)) < 1e-9, (c0.id, dc)
        assert np.max(np.abs(c1.rotation - c0.rotation)) < 1e-9
        assert abs(c1.focal_length_px - c0.focal_length_px) < 1e-6
        assert abs(c1.principal_point_px - c0.principal_point_px) < 1e-6
        if bc.refined:
            assert bc.rms_after < 1e-10 < bc.rms_before


def test_degenerate_takes_are_reported():
    take, rig = _take(30)
    body = take.bodies[0]
    # a camera that sees nothing: not refined, with the reason
    blind = rig.cameras[5].id
    keep = take.observations.camera != blind
    from dataclasses import replace

    take_b = replace(take, observations=take.observations.select(keep))
    res = self_calibrate(
        take_b, rig, body, take.truth[body.name], fix=[0, 1, 2, 3], q_rotation=None, q_translation=None
    )
    bc = next(c for c in res.cameras if c.id == blind)
    assert not bc.refined and "saw 0 planes" in bc.reason
    assert res.rig.camera(blind) is rig.camera(blind)
    # a body that only translates: reported in the warnings
    sc_motion = {
        "type": "synthetic",
        "params": {
            "amplitude_m": [0.3, 0.3, 0.2],
            "freq_hz": [0.3, 0.5],
            "spin_turns_per_s": [0.0, 0.0],
            "wobble_deg": 0.0,
        },
    }
    take_t, _ = _take(30, motion=sc_motion)
    res = self_calibrate(
        take_t, rig, body, take_t.truth[body.name], fix=[0, 1, 2, 3], q_rotation=None, q_translation=None
    )
    assert any("translation only" in w for w in res.warnings)
    with pytest.raises(ValueError, match="usable frames"):
        self_calibrate(take, rig, body, np.full((take.n_frames, 7), np.nan))


def test_calibrate_cli_self_calibration(tmp_path, capsys):
    from graphmocap.cli.main import main
    from graphmocap.io.schema import write_rig
    from graphmocap.io.take_io import write_take

    take, rig = _take(40, motion=WIDE)
    write_take(take, tmp_path / "take", readings=take.observations.reading)
    pert = _perturb(rig, {0, 1, 2, 3}, np.random.default_rng(4))
    write_rig(pert, tmp_path / "initial.yaml")
    out = tmp_path / "rig.yaml"
    args = ["calibrate", str(tmp_path / "take"), "--rig", str(tmp_path / "initial.yaml"), "--fix", "0,1,2,3"]
    rc = main([*args, "--frame-step", "2", "--out", str(out), "--report", str(tmp_path / "r.json")])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "gauge: cameras [0, 1, 2, 3] fixed" in text
    got, _ = read_rig(out)
    # the default priors (WNOA motion, weak intrinsics) bias a noise-free take slightly; still much closer than the start
    for c0, c1, cp in zip(rig.cameras, got.cameras, pert.cameras, strict=True):
        if c0.id > 3:
            y = c0.rotation[:, 1]
            d1, dp = c1.position - c0.position, cp.position - c0.position
            d1, dp = d1 - (d1 @ y) * y, dp - (dp @ y) * y
            assert np.linalg.norm(d1) < 0.2 * np.linalg.norm(dp)
            assert abs(c1.focal_length_px - c0.focal_length_px) < 0.2 * abs(cp.focal_length_px - c0.focal_length_px)
    import json

    rep = json.loads((tmp_path / "r.json").read_text())
    assert all(c["rms_after_m"] < c["rms_before_m"] for c in rep["cameras"] if c["refined"])
    assert main([*args, "--fix", "0,99", "--out", str(out)]) == 2
    assert "not in the rig" in capsys.readouterr().err


def test_schur_covariances_equal_the_dense_ones_without_a_motion_prior():
    take, rig = _take(16, motion=WIDE)
    body = take.bodies[0]
    pert = _perturb(rig, {0, 1, 2, 3}, np.random.default_rng(8))
    kw = dict(fix=[0, 1, 2, 3], frame_step=2, q_rotation=None, q_translation=None, max_iterations=5)
    dense = self_calibrate(take, pert, body, take.truth[body.name], **kw)
    schur = self_calibrate(take, pert, body, take.truth[body.name], dense_limit=0, **kw)
    for a, b in zip(dense.cameras, schur.cameras, strict=True):
        if a.refined:
            np.testing.assert_allclose(b.std_pose, a.std_pose, rtol=1e-6)
            np.testing.assert_allclose(b.std_intrinsics, a.std_intrinsics, rtol=1e-6)


def test_bundle_adjustment_of_projective_cameras():
    take, rig = _take(60, motion=WIDE)
    fixed = {0, 1, 2, 3}
    pert = _perturb(rig, fixed, np.random.default_rng(9))
    proj = Rig(tuple(ProjectiveCamera.from_linear(c) for c in pert.cameras))
    body = take.bodies[0]
    res = self_calibrate(
        take, proj, body, take.truth[body.name], fix=sorted(fixed), frame_step=2, q_rotation=None, q_translation=None
    )
    X = np.random.default_rng(3).uniform([-0.8, -0.8, 0.5], [0.8, 0.8, 1.5], (50, 3))
    for c0, c1 in zip(rig.cameras, res.rig.cameras, strict=True):
        assert isinstance(c1, ProjectiveCamera)
        u0, vis = c0.reading_of(X)
        u1, _ = c1.reading_of(X)
        assert np.max(np.abs(u1[vis] - u0[vis])) < 1e-6  # the same readings as the true camera


DIST = {"center": 2048.0, "scale": 2048.0, "k1": 1e-3, "curve": 2e-3}


def _distorted_take(frames: int):
    """The plate seen by the 12-camera ring as distorting projective sensors: the readings re-made with them."""
    from dataclasses import replace

    from graphmocap.core.geometry import quat_to_rotmat
    from graphmocap.core.readings import planes_from_readings

    take, lin = _take(frames, motion=WIDE)
    rng = np.random.default_rng(21)
    rig = Rig(
        tuple(
            ProjectiveCamera.from_linear(
                c, {**DIST, "k1": DIST["k1"] * rng.uniform(0.5, 1.5), "curve": DIST["curve"] * rng.uniform(0.5, 1.5)}
            )
            for c in lin.cameras
        )
    )
    obs = take.observations
    b = take.bodies[0]
    pose = take.truth[b.name][obs.frame]
    Xw = np.einsum("nab,nb->na", quat_to_rotmat(pose[:, 3:]), b.points[b.index_of(obs.marker)]) + pose[:, :3]
    u = np.empty(len(obs))
    for cam in rig.cameras:
        m = obs.camera == cam.id
        u[m] = cam.reading_of(Xw[m])[0]
    n, d, sg = planes_from_readings(rig, obs.camera, u)
    return replace(take, rig=rig, observations=replace(obs, normal=n, offset=d, sigma=sg, reading=u)), lin, rig


@pytest.mark.parametrize("where", ["generic", "on_focal_plane"])
def test_distortion_jacobians_match_central_differences(where):
    from gtsam.symbol_shorthand import D

    rng = np.random.default_rng(12)
    body = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.3, 3)), np.array([0.1, -0.2, 1.0]))
    c = np.array([2.5, 0.4, 1.2])
    z = -c / np.linalg.norm(c)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    cam = gtsam.Pose3(gtsam.Rot3(np.column_stack([x, np.cross(z, x), z])), c)
    intr = np.array([[2900.0, 2048.0]])
    Xb = rng.normal(0, 0.1, (8, 3))
    if where == "on_focal_plane":  # q_y = 0: v = 0, the curve term's column vanishes
        qs = [cam.transformTo(body.transformFrom(p)) for p in Xb]
        Xb = np.array([body.transformTo(cam.transformFrom(np.array([q[0], 0.0, q[2]]))) for q in qs])
    u = np.array([intr[0, 0] * q[0] / q[2] + intr[0, 1] for q in (cam.transformTo(body.transformFrom(p)) for p in Xb)])
    u += rng.normal(0, 3.0, 8)
    base = dict(DIST)
    terms = ("k1", "k2", "curve")
    off = gtsam.Pose3(gtsam.Rot3.Expmap([0.02, -0.05, 0.03]), np.array([0.1, 0.05, -0.02]))  # a station's camera
    f = CameraPlaneFrameFactor(
        X(0), Xb, u, np.full(8, 1e-2), np.zeros(8, int), [off], np.array([0]), [C(0)], [cam.compose(off.inverse())],
        [None], intr, None, "none", None, None, [D(0)], [(base, terms)],
    )  # fmt: skip
    values = gtsam.Values()
    values.insert(X(0), body)
    values.insert(C(0), cam.compose(off.inverse()))
    values.insert(D(0), np.array([1.5e-3, -4e-4, 2.5e-3]))
    assert list(f.keys()) == [X(0), C(0), D(0)]
    A, _ = f.linearize(values).jacobian()
    num = _numerical_jacobians(f, values)  # body pose, camera pose (through v too: the curve term), terms
    for a, n in zip([A[:, :6], A[:, 6:12], A[:, 12:15]], num, strict=True):
        np.testing.assert_allclose(a, n, atol=1e-5 * max(1.0, np.max(np.abs(n))), rtol=1e-5)
    assert np.max(np.abs(num[2])) > 1.0  # the terms move the planes
    if where == "on_focal_plane":
        np.testing.assert_allclose(A[:, 14], 0.0, atol=1e-9 * np.max(np.abs(num[2])))


@pytest.mark.parametrize("refine", [("distortion",), ("pose", "distortion")])
def test_bundle_adjustment_recovers_distortion_terms(refine):
    take, lin, true = _distorted_take(60)
    fixed = {0, 1, 2, 3}
    rng = np.random.default_rng(14)
    start = []
    for c in true.cameras:
        if c.id in fixed:
            start.append(c)
            continue
        d = dict(c.distortion)
        d["k1"] *= 1 + 0.5 * rng.normal()  # tens of percent off: a nominal lens model
        d["curve"] += 1e-3 * rng.normal()
        P = c.matrix
        if "pose" in refine:  # the pose off by ~1 mm / 1 mrad (the intrinsics known)
            p = camera_params(c)
            dp = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 1e-3, 3)), rng.normal(0, 1e-3, 3))
            P = camera_from_params(c, type(p)(p.pose.compose(dp), p.f, p.u0, d)).matrix
        start.append(ProjectiveCamera(c.id, P, d, c.noise_px, c.reading_min, c.reading_max, c.max_range_m))
    body = take.bodies[0]
    kw = dict(fix=sorted(fixed), frame_step=2, q_rotation=None, q_translation=None)
    res = self_calibrate(take, Rig(tuple(start)), body, take.truth[body.name], refine=refine, **kw)
    X3 = np.random.default_rng(3).uniform([-0.8, -0.8, 0.5], [0.8, 0.8, 1.5], (50, 3))
    for c0, c1, cs, bc in zip(true.cameras, res.rig.cameras, start, res.cameras, strict=True):
        u0, vis = c0.reading_of(X3)
        assert np.max(np.abs(c1.reading_of(X3)[0][vis] - u0[vis])) < 1e-6  # px: the true camera's readings
        if c0.id in fixed:
            continue
        assert np.max(np.abs(cs.reading_of(X3)[0][vis] - u0[vis])) > 0.05  # the start was measurably wrong
        assert bc.refined and set(bc.d_distortion) == {"k1", "curve"}
        for k in ("k1", "curve"):
            assert c1.distortion[k] == pytest.approx(c0.distortion[k], abs=1e-9), (c0.id, k)
            assert 0 < bc.std_distortion[k] < 0.1
        assert bc.rms_after < 1e-10 < bc.rms_before


def test_distortion_refinement_lists_cameras_without_a_model():
    take, rig = _take(20, motion=WIDE)
    body = take.bodies[0]
    res = self_calibrate(
        take, rig, body, take.truth[body.name], refine=("pose", "distortion"), fix=[0, 1, 2, 3],
        q_rotation=None, q_translation=None, max_iterations=3,
    )  # fmt: skip
    assert any("no distortion model" in w for w in res.warnings)
    assert all(not c.d_distortion for c in res.cameras)
