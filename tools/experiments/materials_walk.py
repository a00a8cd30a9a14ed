"""`refrec experiment materials-walk`: floor-material awareness on the seven floors (issue 5;
the paper's Figure 7).

Same three estimators as ``tools.experiments.shadow_walk`` (``vlp``, ``fused``, ``fused_gated``
with material awareness and shadow gating) on ``materials-walk``; the segments are the
material zones: each instant is labelled by the room.yaml material under the image centre's
floor point at the true pose, and every material's horizontal p90 is reported (target: none
worse than 0.35 m).  ``difficult_mask`` marks black mat, glossy wood and artificial grass.
"""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from tools.experiments.shadow_walk import _p90, receiver_config, run_walk, summarise

DIFFICULT = ("black_mat", "glossy_wood", "artificial_grass")
# the experiment's walks: the seven-floor room, and its room, fixtures and route over one glossy
# floor (datasets/sim/scenarios; session 10: the specular lobe without the zones' edges)
SCENARIOS = ("materials-walk", "materials-walk-marble", "materials-walk-glossy")


def centre_material(rec, t_ns: np.ndarray) -> np.ndarray:
    """(N,) material under the image centre's floor point at the true pose."""
    from tools.evaluation.metrics import interpolate_positions, interpolate_rotations
    from vlp.joint import floor_points_from_pose
    from vlp.pose import undistort_pixels

    gt = rec.groundtruth
    cam = rec.camera
    uv = undistort_pixels(cam, np.array([[cam.width / 2.0, cam.height / 2.0]]))
    p = interpolate_positions(gt.t_ns, gt.p_m, t_ns)
    R = interpolate_rotations(gt.t_ns, gt.q_wxyz, t_ns)
    xy = np.array([floor_points_from_pose(cam, p[i], R[i], uv)[0][0, :2] for i in range(len(t_ns))]).reshape(-1, 2)
    return rec.room.material_at(xy)


def difficult_mask(rec, t_ns: np.ndarray) -> np.ndarray:
    return np.isin(centre_material(rec, t_ns).astype(str), DIFFICULT)


def per_material(rec, err) -> dict[str, float | None]:
    mats = centre_material(rec, err.assoc.t_ns).astype(str)
    h = err.horizontal_m
    return {m: _p90(h[mats == m]) for m in sorted(set(mats))}


def materials_gating(vlp_config):
    """The gate of ``fused_gated`` on materials-walk: ``shadow_walk.default_gating`` (the tracker's
    gate) plus, for the floor edges a walking window crosses (``vlp.edges``; session 6,
    out/s6-materials/SUMMARY.md):

    - ``robust_pnp`` (30 px, 8 POIs): a rejected pose is solved again without its worst POIs
      (``vlp.edges.robust_floor_pose``): a POI whose floor changed albedo inside the window has
      a floor point metres off (median 1.46 m against 0.32 m on the same walk without zones);
    - ``min_pose_pois`` 6 and ``pose_height_m`` 0.5-2.0 m: most of the loop's poses from 4-5
      POIs were degenerate (height ~0 m, tilt 45-135 deg, yaw up to 180 deg off: the vlp_gated
      yaw p90 of 113-165 deg); the filter's tilt check dropped them already, so they only
      spoiled ``vlp_gated``.
    Seeds 0, 1 (tune), fused_gated horizontal p90 / worst material p90, m: 0.524 / 0.551 and
    0.679 / 0.700 with the tracker's gate alone; 0.486 / 0.607 and 0.591 / 0.603 with this one;
    vlp_gated yaw p90 165 / 74 deg -> 4.5 / 5.4 deg."""
    from dataclasses import replace

    from tools.experiments.shadow_walk import default_gating

    return replace(default_gating(vlp_config), robust_pnp=(30.0, 8), min_pose_pois=6, pose_height_m=(0.5, 2.0))


def placement_gating(vlp_config, placement=None):
    """``materials_gating`` with the POIs placed per window away from the floor-zone edges
    (``vlp.placement``; session 7, out/s7-place/SUMMARY.md): 45 candidates (``spread:9x5``, which
    contains the tracker's ``spread:5x3``), per window the zone-clean ones at the filter's
    predicted poses, spread over the image; the tracker's 15 POIs when fewer than ``min_pois``
    are clean.  ``placement``: a ``vlp.placement.PlacementConfig`` (default: margin 0.05 m, up to
    15 POIs, at least 8, fallback to the 15: the best variant on the tune seeds' worst material).

    Not the experiment's gate: better on the tune seeds, worse held out on the target metric.
    fused_gated horizontal p90 / worst material p90 (m), seeds 0, 1 (tune) | 2, 3 (held out),
    same tree: ``materials_gating`` 0.486 / 0.607, 0.591 / 0.603 | 0.608 / 0.651, 0.664 / 0.669;
    this default 0.541 / 0.549, 0.533 / 0.545 | 0.562 / 0.646, 0.551 / 0.697 (median fused_gated
    over 0-3 0.546 against 0.600, worst material 0.697 against 0.669); margin 0.1 0.457 / 0.571,
    0.600 / 0.639 | 0.573 / 0.649, 0.594 / 0.666; margin 0.1 preferring POIs in the LEDs' square
    (+0.3 m) 0.566 / 0.735, 0.413 / 0.539 | 0.629 / 0.631, 0.523 / 0.697.  The loop still gets
    5-15 accepted fixes per seed.  CPU about 2x the run's (52-68 s against 28-29 s per seed),
    mostly ``vlp.materials.MaterialTracker.push`` over 45 patches (~60 % of a profiled run; the
    placement itself ~8 %), until session 11 batched its patch statistics
    (``vlp.material_batch``): on 20 s of materials-walk ``push`` took 2.3 s against 11.7 s."""
    from dataclasses import replace

    from vlp.placement import PlacementConfig

    if placement is None:
        placement = PlacementConfig(margin_m=0.05)
    return replace(materials_gating(vlp_config), candidate_layout="spread:9x5", placement=placement)


def specular_gating(vlp_config):
    """``materials_gating`` plus the specular pair gate (``vlp.specular``, default half-angles:
    glossy wood 0.2 rad, marble 0.3 rad): the pairs whose LED's mirror lobe the predicted pose
    puts on their POI are left out of the fit.  Session 10 (out/s10-lead/SUMMARY.md;
    ``--gate specular`` against ``--gate materials``, ``--seeds 3``), fused_gated horizontal p90
    (m) / yaw p90 (deg), seeds 0 / 1 / 2:
    - materials-walk-marble: 0.594 / 4.56, 0.549 / 2.82, 0.549 / 8.24 against 0.811 / 23.58,
      0.651 / 6.31, 0.580 / 10.36;
    - materials-walk-glossy: 0.639 / 16.39, 0.576 / 5.75, 0.594 / 5.51 against 0.726 / 17.22,
      0.670 / 11.30, 0.643 / 8.69.
    On materials-walk itself (the zones), seeds 0-3, mixed: 0.696 / 0.535 / 0.670 / 0.468
    against 0.663 / 0.618 / 0.606 / 0.400, worst material 0.810 against 0.704.  So it is not
    the experiment's gate."""
    from dataclasses import replace

    from vlp.specular import SpecularConfig

    return replace(materials_gating(vlp_config), specular=SpecularConfig())


def run(seed: int = 0, quick: bool = False, out_dir: str | Path | None = None,
        ranging: str = "oracle_fixtures", room_path: str | Path | None = None,
        recordings: str | Path | None = None, n_seeds: int = 3, gating=None,
        receiver: str = "tracker", scenario: str = "materials-walk") -> dict[str, Any]:
    """The experiment as a JSON-able dict.  ``quick``: one seed, the first 20 s.  ``room_path``
    / ``recordings`` / ``receiver``: as ``tools.experiments.shadow_walk.run`` (the materials room
    has its own fixtures, seed 5252: a room calibrated on paper-calib does not fit it).
    ``gating``: the ``fused_gated`` gate (default ``materials_gating``).  ``scenario``: one of
    ``SCENARIOS``, materials-walk or its room and route over one glossy floor (``--scenario``)."""
    if scenario not in SCENARIOS:
        from datasets.errors import ConfigError

        raise ConfigError(f"materials-walk: scenario must be one of {', '.join(SCENARIOS)}, got {scenario!r}")
    receiver_config(receiver)
    from datasets.recording import read_recording
    from tools.evaluation.metrics import estimator_errors, truth_from

    if gating is None:
        gating = materials_gating(receiver_config(receiver))
    seeds = [seed] if quick else [seed + i for i in range(n_seeds)]
    duration = 20.0 if quick else None
    out_path = Path(out_dir) if out_dir is not None else None
    per_seed = []
    with tempfile.TemporaryDirectory(prefix="materials_walk_") as tmp:
        work = Path(recordings) if recordings is not None else Path(tmp)
        for s in seeds:
            res = run_walk(scenario, s, duration, work, segment="materials", out_dir=out_path,
                           keep=True, ranging=ranging, room_path=room_path, gating=gating, receiver=receiver)
            rec = read_recording(res["recording"])
            res["per_material_horizontal_p90_m"] = {
                name: per_material(rec, estimator_errors(truth_from(rec), traj))
                for name, traj in res.pop("_trajectories").items()}
            per_seed.append(res)
    summary = summarise(per_seed)
    worst = {}
    for name in ("vlp", "fused", "vlp_gated", "fused_gated"):
        vals = [v for s in per_seed for v in s["per_material_horizontal_p90_m"].get(name, {}).values() if v is not None]
        worst[name] = max(vals) if vals else None
    return {"experiment": "materials-walk", "scenario": scenario, "seeds": seeds, "quick": quick,
            "ranging": per_seed[0]["ranging"], "receiver": receiver, "fused_filter": "pdr_filter",
            "gating": gating.to_dict(),
            "summary_median_over_seeds": summary, "worst_material_p90_m": worst,
            "targets_met": {"fused_gated_no_material_worse_than_0.35_m":
                            None if worst["fused_gated"] is None else bool(worst["fused_gated"] <= 0.35)},
            "per_seed": per_seed}


def simulated_patches(n_poses: int, rng: np.random.Generator, *, frames_per_pose: int = 2,
                      scenario: str = "materials-walk", layout: str = "grid:5", fixtures: bool = True,
                      session4: bool = False):
    """Labelled simulated floor patches for ``vlp.materials``: (features (N, 5), labels (N,),
    kappa).  Random hand-held poses (height 1.1-1.2 m, pitch 20-36 deg, any heading) over the
    scenario's floor, no body; every candidate POI whose footprint (centre and four corners,
    +-0.05 m around the centre's floor point) is one material inside the floor is a sample.  The
    window DC is the noise-free mean of the LED terms (``World.source_gains_dn``: what the
    sliding DFT's mean converges to at a still pose); the spatial statistics come from
    ``frames_per_pose`` noisy rendered frames (``vlp.materials.frame_patch_measures``).
    ``fixtures``: the illumination model knows the LEDs' power and Lambertian order (the
    simulator's fixture values, as ``room_with_fixtures`` gives the materials-walk tracker; a
    calibrated room.yaml carries them too), else unit-power m = 1 LEDs (session 4).  ``kappa``
    is fitted on the white-mat samples.  ``session4``: also return session 4's features of the
    same samples (unit-power m = 1 illumination, per-frame median coherence) as a second
    (features, kappa) pair: (features, labels, kappa, (features_s4, kappa_s4))."""
    from dataclasses import replace

    from datasets.frames import matrix_from_euler_ypr
    from datasets.sim import World, load_scenario
    from datasets.sim.engine import camera_model
    from vlp.materials import frame_patch_measures, patch_features, predicted_illumination
    from vlp.joint import floor_points_from_pose
    from vlp.poi import layout_from_config
    from vlp.pose import undistort_pixels

    sc = load_scenario(scenario)
    world = World(replace(sc, body=replace(sc.body, shadow=False)), rng=rng)
    cam = camera_model(sc)
    lay = layout_from_config(layout, 32, cam.resolution)
    uv = undistort_pixels(cam, lay.patch_centers_px)
    room = world.room
    T = cam.exposure_s
    n_led = world.n_leds_on
    dcs, illums, illums_unit, stats, labels = [], [], [], [], []
    lo, hi = np.array([-0.2, -0.2]), np.array([4.2, 4.2])
    for _ in range(n_poses):
        p = np.array([*rng.uniform(lo, hi), rng.uniform(1.1, 1.2)])
        R = matrix_from_euler_ypr(rng.uniform(-np.pi, np.pi), np.radians(rng.uniform(20, 36)), rng.normal(0, 0.05))
        F, hit = floor_points_from_pose(cam, p, R, uv)
        gains = world.source_gains_dn(R, p, body=False)
        frames = [world.render(float(rng.uniform(0, 10)), R, p, body=False, rng=rng).astype(float)
                  for _ in range(frames_per_pose)]
        illum_unit = predicted_illumination(F, room.led_positions_m)
        illum = (predicted_illumination(F, room.led_positions_m, world.fixtures.power_factor, world.fixtures.lambertian_m)
                 if fixtures else illum_unit)
        for i in range(len(lay)):
            (v0, v1), (u0, u1) = lay.rows[i], lay.cols[i]
            corners = F[i, :2] + np.array([[0, 0], [0.05, 0.05], [-0.05, 0.05], [0.05, -0.05], [-0.05, -0.05]])
            mats = set(room.material_at(corners))
            b = np.asarray(room.floor_bounds_m)
            if not hit[i] or len(mats) != 1 or not np.all((corners >= b[0] + 0.05) & (corners <= b[1] - 0.05)):
                continue
            dc = None
            for tile, per in zip(world.tiles, gains):
                if tile.c0 <= u0 and u1 <= tile.c0 + tile.w and tile.r0 <= v0 and v1 <= tile.r0 + tile.h:
                    dc = sum(float(per[k][v0 - tile.r0:v1 - tile.r0, u0 - tile.c0:u1 - tile.c0].mean())
                             for k in range(n_led)) * T
                    break
            if dc is None:
                continue
            dcs.append(dc)
            illums.append(illum[i])
            illums_unit.append(illum_unit[i])
            stats.append([frame_patch_measures(f[v0:v1, u0:u1]) for f in frames])
            labels.append(mats.pop())
    dcs, illums, labels = np.array(dcs), np.array(illums), np.array(labels, dtype=object)
    white = labels == "white_mat"
    kappa = float(np.median(dcs[white] / (illums[white] * 0.80))) if np.any(white) else 1.0
    st = np.transpose(np.array(stats), (1, 0, 2))  # (frames, N, 8)
    feats = patch_features(dcs, illums, kappa, st)
    if not session4:
        return feats, labels, kappa
    illums_unit = np.array(illums_unit)
    kappa4 = float(np.median(dcs[white] / (illums_unit[white] * 0.80))) if np.any(white) else 1.0
    return feats, labels, kappa, (patch_features(dcs, illums_unit, kappa4, st[..., :4]), kappa4)
