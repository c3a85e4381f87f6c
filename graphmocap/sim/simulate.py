"""Simulate a take: true motion → linear-camera readings → noisy planes, with visibility and faults.

Pipeline per take (all vectorised over frames × markers, one pass per camera):

1. true poses at the frame times (and, with sequential strobing, at the strobe times of each marker);
2. marker world positions ``p = R X + t``;
3. per camera: reading ``u`` and visibility (field of view, in front, range — the camera's own
   ``reading_of``), recorded gaps, facing-away occlusion, random occlusion spans;
4. dropout bursts (at most a few planes per body and frame, down to zero);
5. reading noise ``u' = u + N(0, σ_u²)`` and the plane through the focal line ``plane_of(u')``;
   ``sigma = plane_sigma(p)``;
6. label swaps and wrong IDs (a plane relabelled with another marker's ID).

Rows are ordered by frame, then marker (so strobe times never decrease), then camera.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from graphmocap.core.model import Observations, Rig, RigidBody, Take
from graphmocap.sim.bodies import offset_marker_ids
from graphmocap.sim.motion import Motion, SyntheticMotion, pose7
from graphmocap.sim.rigs import rig_volume_center, with_noise
from graphmocap.sim.visibility import dropout_bursts, facing_visible, marker_normals, occlusion_spans

__all__ = ["simulate", "synthetic_motions", "n_frames_of"]

_WRONG_ID_SCOPES = ("any", "same_body", "other_body")


def n_frames_of(spec: dict) -> int:
    """Frame count of a spec: ``frames``, else ``round(duration_s · rate_hz)``."""
    if spec.get("frames") is not None:
        return int(spec["frames"])
    if spec.get("duration_s") is not None:
        return int(round(float(spec["duration_s"]) * float(spec["rate_hz"])))
    raise ValueError("spec needs 'frames' or 'duration_s'")


def synthetic_motions(
    spec_motion: dict, rng: np.random.Generator, n_bodies: int, default_center: np.ndarray
) -> list[SyntheticMotion]:
    """One :class:`SyntheticMotion` per body from a ``motion: {type: synthetic, params: {...}}`` block.

    ``params`` are the keyword arguments of :meth:`SyntheticMotion.random`, plus ``body_offsets_m``
    (``(n_bodies, 3)`` centre offsets; default: bodies 0.5 m apart along x, centred). ``center``
    defaults to the rig's volume centre.
    """
    params = dict(spec_motion.get("params") or {})
    center = np.asarray(params.pop("center", default_center), float)
    offsets = params.pop("body_offsets_m", None)
    if offsets is None:
        offsets = np.zeros((n_bodies, 3))
        offsets[:, 0] = 0.5 * (np.arange(n_bodies) - 0.5 * (n_bodies - 1))
    offsets = np.asarray(offsets, float).reshape(n_bodies, 3)
    return [SyntheticMotion.random(rng, center=center + offsets[k], **params) for k in range(n_bodies)]


def simulate(
    spec: dict,
    rng: np.random.Generator,
    *,
    rig: Rig,
    bodies: Sequence[RigidBody],
    motion: Motion | Sequence[Motion] | None = None,
    marker_visible: Sequence[np.ndarray | None] | None = None,
) -> Take:
    """Simulate one take.

    Parameters
    ----------
    spec : dict with keys (all optional except the frame count)

        - ``name`` (str), ``seed`` (int, recorded in meta only), ``rate_hz`` (default 300),
          ``frames`` or ``duration_s``, ``start_time`` (s, default 0)
        - ``noise_px``: reading noise override for every camera (px, 1σ); ``sigma_px``: noise used
          for the reported plane sigma (default: the actual reading noise; lets a noise-free take
          still carry usable weights)
        - ``wrong_id_rate`` (fraction of rows), ``wrong_id_scope``: ``any`` | ``same_body`` | ``other_body``
        - ``dropouts``: ``{bursts, length_s (s or [lo, hi]), max_planes (int or list), margin_s}``
        - ``strobe`` (bool): marker ``j`` of ``M`` (across all bodies) is measured at ``t + j·Δt/M``;
          ``"irregular"``: every plane (frame, marker, camera) at its own time ``t + U[0, Δt)`` (as Lighthouse
          sweep hits are), so within a frame the plane times are in no particular order
        - ``occlusion``: ``{facing: {normals: radial|z|..., max_angle_deg},
          spans: {per_marker_per_s, length_s: [lo, hi], camera_fraction}}``
        - ``label_swaps``: ``[{frame, a, b}]`` with marker IDs: in that frame the planes of ``a`` and
          ``b`` carry each other's IDs (a recorded labelling fault)
        - ``motion``: ``{type: synthetic, params: {...}}`` used when ``motion`` is not given
    rng : the only source of randomness
    rig : cameras
    bodies : rigid bodies; if their marker IDs collide, body ``k`` gets ``100·k`` added
    motion : one motion per body (or one for a single body); default: synthetic from ``spec``
    marker_visible : per body ``None`` or ``(n_frames, M)`` bool, recorded visibility (gaps)

    Returns
    -------
    Take with ``observations`` (with the noisy readings ``u`` the planes were made from in
    ``observations.reading``), ``truth`` (per body ``(n_frames, 7)`` at the frame times — with
    strobing, the measuring time of the first marker) and
    ``meta``: ``scenario``, ``seed``, ``wrong_id_rows`` / ``wrong_id_true_marker`` (row indices and
    true IDs of relabelled rows), ``label_swap_rows``, ``dropout_frames``, ``dropout_bursts``,
    ``planes_per_frame`` and ``markers_per_frame`` (per body, by true ID), ``strobe_offsets_s``
    (``[marker ID, offset]`` pairs) and settings.
    """
    rate = float(spec.get("rate_hz", 300.0))
    n_frames = n_frames_of({**spec, "rate_hz": rate})
    start_time = float(spec.get("start_time", 0.0))
    bodies = list(bodies)
    all_ids = np.concatenate([b.marker_ids for b in bodies])
    if len(np.unique(all_ids)) != len(all_ids):
        bodies = list(offset_marker_ids(bodies))
    n_bodies = len(bodies)

    # --- cameras with the effective noise
    if spec.get("noise_px") is not None:
        rig = with_noise(rig, float(spec["noise_px"]))
    cams = rig.cameras
    n_cams = len(cams)
    sigma_px = spec.get("sigma_px")

    # --- motions
    motions: list[Motion]
    if motion is None:
        motions = list(synthetic_motions(spec.get("motion") or {}, rng, n_bodies, rig_volume_center(rig)))
    elif n_bodies == 1 and not isinstance(motion, Sequence):
        motions = [motion]
    else:
        motions = list(motion)  # type: ignore[arg-type]
    if len(motions) != n_bodies:
        raise ValueError(f"simulate: {len(motions)} motions for {n_bodies} bodies")

    # --- marker table across bodies
    ids = np.concatenate([b.marker_ids for b in bodies])
    body_of_col = np.concatenate([np.full(b.n_markers, k) for k, b in enumerate(bodies)])
    n_cols = len(ids)
    frame_times = start_time + np.arange(n_frames) / rate
    irregular = spec.get("strobe", False) == "irregular"
    strobe = bool(spec.get("strobe", False)) and not irregular
    offsets = np.arange(n_cols) / (n_cols * rate) if strobe else np.zeros(n_cols)  # t_j = t + j·Δt/M
    # irregular: plane (f, marker, camera) measured at t_f + U[0, Δt) (drawn only then: other takes keep their stream)
    irr = rng.uniform(0.0, 1.0 / rate, (n_frames, n_cols, n_cams)) if irregular else None
    P_cam = np.empty((n_frames, n_cols, n_cams, 3)) if irregular else None  # marker positions per camera

    truth: dict[str, np.ndarray] = {}
    P = np.empty((n_frames, n_cols, 3))  # marker world positions at their measuring times
    Rcol = np.empty((n_frames, n_cols, 3, 3))  # body rotation at each marker's measuring time
    col = 0
    for b, mot in zip(bodies, motions, strict=True):
        t_f, R_f = mot.poses(frame_times)
        truth[b.name] = pose7(t_f, R_f)
        for j in range(b.n_markers):
            if strobe:
                t_j, R_j = mot.poses(frame_times + offsets[col])
            else:
                t_j, R_j = t_f, R_f
            P[:, col] = np.einsum("fab,b->fa", R_j, b.points[j]) + t_j  # p = R X + t
            Rcol[:, col] = R_j
            for ci in range(n_cams if irregular else 0):
                assert irr is not None and P_cam is not None  # irregular: both allocated above
                t_c, R_c = mot.poses(frame_times + irr[:, col, ci])
                P_cam[:, col, ci] = np.einsum("fab,b->fa", R_c, b.points[j]) + t_c  # p = R(τ) X + t(τ)
            col += 1

    # --- per-marker visibility independent of the camera: recorded gaps
    vis_marker = np.ones((n_frames, n_cols), bool)
    if marker_visible is not None:
        col = 0
        for b, mv in zip(bodies, marker_visible, strict=True):
            if mv is not None:
                mv = np.asarray(mv, bool)
                if mv.shape != (n_frames, b.n_markers):
                    raise ValueError(
                        f"marker_visible for {b.name!r}: shape {mv.shape}, expected {(n_frames, b.n_markers)}"
                    )
                vis_marker[:, col : col + b.n_markers] = mv
            col += b.n_markers

    occ = spec.get("occlusion") or {}
    facing = occ.get("facing")
    normals_w = None
    if facing:
        nb = np.concatenate([marker_normals(b, facing.get("normals", "radial")) for b in bodies])
        normals_w = np.einsum("fcab,cb->fca", Rcol, nb)  # n_world = R n_body
        max_angle = np.radians(float(facing.get("max_angle_deg", 80.0)))
    del Rcol
    spans_cfg = occ.get("spans")
    hidden = None
    span_list: list[list[int]] = []
    if spans_cfg:
        hidden, span_list = occlusion_spans(
            rng,
            n_frames,
            n_cols,
            n_cams,
            rate,
            per_marker_per_s=float(spans_cfg.get("per_marker_per_s", 0.1)),
            length_s=spans_cfg.get("length_s", (0.05, 0.3)),
            camera_fraction=float(spans_cfg.get("camera_fraction", 0.5)),
        )

    # --- readings and visibility, one pass per camera
    flat_P = P.reshape(-1, 3)
    U = np.empty((n_frames, n_cols, n_cams))
    VIS = np.empty((n_frames, n_cols, n_cams), bool)
    for ci, cam in enumerate(cams):
        P_c = flat_P if P_cam is None else np.ascontiguousarray(P_cam[:, :, ci]).reshape(-1, 3)
        u, vis = cam.reading_of(P_c)
        vis &= vis_marker.reshape(-1)
        if normals_w is not None:
            vis &= facing_visible(P_c, normals_w.reshape(-1, 3), cam.position, max_angle)
        if hidden is not None:
            vis &= ~hidden[ci].reshape(-1)
        U[:, :, ci] = u.reshape(n_frames, n_cols)
        VIS[:, :, ci] = vis.reshape(n_frames, n_cols)

    # --- dropout bursts: at most k planes per body and frame
    drop = spec.get("dropouts") or {}
    bursts = []
    if int(drop.get("bursts", 0) or 0) > 0:
        bursts = dropout_bursts(
            rng,
            n_frames,
            rate,
            bursts=int(drop["bursts"]),
            length_s=drop.get("length_s", (0.05, 0.2)),
            max_planes=drop.get("max_planes", (0, 3, 5, 1, 4, 2)),
            margin_s=float(drop.get("margin_s", 0.5)),
        )
    body_cols = [np.flatnonzero(body_of_col == k) for k in range(n_bodies)]
    for start, stop, cap in bursts:
        for f in range(start, stop):
            for cols in body_cols:
                sub = VIS[f, cols]  # (M_b, C)
                on = np.flatnonzero(sub)
                if len(on) > cap:
                    keep = np.zeros(sub.size, bool)
                    keep[rng.choice(on, size=cap, replace=False)] = True
                    VIS[f, cols] = keep.reshape(sub.shape)
    dropout_frames = sorted({f for s, e, _ in bursts for f in range(s, e)})
    planes_per_frame = {
        b.name: VIS[:, body_cols[k]].sum(axis=(1, 2)).astype(int).tolist() for k, b in enumerate(bodies)
    }
    # planes of one marker all pass through it: fewer than 3 markers never fix the pose, whatever the plane count
    markers_per_frame = {
        b.name: VIS[:, body_cols[k]].any(axis=2).sum(axis=1).astype(int).tolist() for k, b in enumerate(bodies)
    }

    # --- rows: frame-major, then marker column, then camera (flatnonzero order)
    idx = np.flatnonzero(VIS)
    del VIS
    frame = idx // (n_cols * n_cams)
    col_of = (idx // n_cams) % n_cols
    ci_of = idx % n_cams
    n_rows = len(idx)
    noise = np.array([c.noise_px for c in cams])
    u_noisy = U.reshape(-1)[idx] + noise[ci_of] * rng.standard_normal(n_rows)  # u' = u + N(0, σ_u²)
    del U
    normal = np.empty((n_rows, 3))
    offset = np.empty(n_rows)
    sigma = np.empty(n_rows)
    by_cam = np.argsort(ci_of, kind="stable")
    bounds = np.searchsorted(ci_of[by_cam], np.arange(n_cams + 1))
    pts = P[frame, col_of] if P_cam is None else P_cam[frame, col_of, ci_of]
    for ci, cam in enumerate(cams):
        rows = by_cam[bounds[ci] : bounds[ci + 1]]
        normal[rows], offset[rows] = cam.plane_of(u_noisy[rows])
        sigma[rows] = cam.plane_sigma(pts[rows], None if sigma_px is None else float(sigma_px))
    time = frame_times[frame] + (offsets[col_of] if irr is None else irr[frame, col_of, ci_of])
    true_marker = ids[col_of]
    reported = true_marker.copy()

    # --- recorded label swaps
    swap_rows: list[int] = []
    for sw in spec.get("label_swaps") or []:
        f, a, b_id = int(sw["frame"]), int(sw["a"]), int(sw["b"])
        in_f = np.flatnonzero(frame == f)
        ra, rb = in_f[true_marker[in_f] == a], in_f[true_marker[in_f] == b_id]
        reported[ra], reported[rb] = b_id, a
        swap_rows += ra.tolist() + rb.tolist()
    swap_rows = sorted(set(swap_rows))

    # --- wrong IDs: each row independently with probability `wrong_id_rate`
    rate_w = float(spec.get("wrong_id_rate", 0.0) or 0.0)
    scope = spec.get("wrong_id_scope", "any")
    if scope not in _WRONG_ID_SCOPES:
        raise ValueError(f"wrong_id_scope must be one of {_WRONG_ID_SCOPES}, got {scope!r}")
    wrong = np.zeros(n_rows, bool)
    if rate_w > 0:
        wrong = rng.random(n_rows) < rate_w
        wrong[swap_rows] = False
        for c in range(n_cols):
            if scope == "same_body" or (scope == "other_body" and n_bodies == 1):
                cand = np.flatnonzero((body_of_col == body_of_col[c]) & (np.arange(n_cols) != c))
            elif scope == "other_body":
                cand = np.flatnonzero(body_of_col != body_of_col[c])
            else:
                cand = np.flatnonzero(np.arange(n_cols) != c)
            rows = np.flatnonzero(wrong & (col_of == c))
            if len(cand) == 0:
                wrong[rows] = False
                continue
            reported[rows] = ids[cand[rng.integers(0, len(cand), size=len(rows))]]
    wrong[swap_rows] = True
    wrong_rows = np.flatnonzero(wrong)

    obs = Observations(
        frame=frame,
        time=time,
        camera=rig.ids[ci_of],
        marker=reported,
        normal=normal,
        offset=offset,
        sigma=sigma,
        reading=u_noisy,  # what the cameras reported: `graphmocap simulate --readings` writes these
    )
    meta = {
        "generator": "graphmocap.sim",
        "scenario": str(spec.get("name", "unnamed")),
        "seed": None if spec.get("seed") is None else int(spec["seed"]),
        "n_observations": int(n_rows),
        "noise_px": sorted({float(c.noise_px) for c in cams}),
        "sigma_px": None if sigma_px is None else float(sigma_px),
        "wrong_id_rate": rate_w,
        "wrong_id_scope": scope,
        "wrong_id_rows": wrong_rows.tolist(),
        "wrong_id_true_marker": true_marker[wrong_rows].tolist(),
        "label_swap_rows": swap_rows,
        "dropout_frames": dropout_frames,
        "dropout_bursts": [[int(s), int(e), int(k)] for s, e, k in bursts],
        "occlusion_spans": span_list,
        "planes_per_frame": planes_per_frame,
        "markers_per_frame": markers_per_frame,
        "strobe": "irregular" if irregular else strobe,
        "strobe_offsets_s": [[int(i), float(o)] for i, o in zip(ids, offsets, strict=True)],
    }
    return Take(
        rate_hz=rate,
        n_frames=n_frames,
        start_time=start_time,
        bodies=tuple(bodies),
        observations=obs,
        rig=rig,
        truth=truth,
        meta=meta,
    )
