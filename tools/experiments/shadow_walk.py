"""`refrec experiment shadow-walk`: shadow-aware gating on the paper's walk (issue 5, Fig. 19).

For each seed: simulate ``paper-walk`` (``quick``: the first 14 s, the first lane and its
turn), then three estimators on the same recording, all with the same VLP receiver
(``receiver``): ``"tracker"`` (default), ``tools.pipeline.tracker_vlp_config()`` (15 POIs
``spread:5x3``, generalized Lambertian model, the joint fit with the AHRS's tilt, a solve every
10 frames), so that ``fused`` is the estimator ``refrec replay`` gives; ``"two-stage"``, its
two-stage set-up (sessions 4-8) every 5 frames; or ``"paper"``, the paper's receiver
(``VlpConfig()``: 3 x 3 POIs, sech model, floor warm start) every 5 frames:

- ``vlp``: VLP-only, ``vlp.estimator.run_vlp`` (no gating);
- ``fused``: the PDR-propagated filter ``fusion.pdr_filter.run_pdr_fused`` over those fixes
  (no gating; the same room-plausibility filter of fixes as the gated loop,
  ``vlp.gated.plausible_fix``, so only the gate differs);
- ``fused_gated``: ``vlp.gated.run_gated_fusion`` (VLP with body-shadow prediction from the
  filter, detection and material awareness, in one loop with the same PDR-propagated filter),
  and its own VLP fixes ``vlp_gated``; the gate is ``default_gating`` (``vlp.gated.tracker_gating``
  over the receiver's POIs) unless ``gating`` is given (``shadow_gating`` adds the shadow-edge
  refit).

Scores (CONVENTIONS.md p90 of absolute errors, by time against the simulator's ground truth):
horizontal position and yaw, overall and in the *shadowed* segment, the instants where the
walker's body (``datasets.sim.occlusion.body_cylinder`` at the true pose and heading) blocks at
least one (POI floor point, LED) pair of the receiver's layout.  ``run`` also measures the gate against that truth
per window (precision / recall of the gated pairs) and writes heat maps of the error over the
floor (paper Fig. 19B/C) when ``out_dir`` is given.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

VLP_HOP = 5  # estimates every 5 frames (10 Hz) for every estimator: the filter needs no more
RECEIVERS = ("tracker", "two-stage", "paper")


def receiver_config(receiver: str = "tracker"):
    """The VLP receiver of every estimator (module docstring): ``"tracker"`` is the replay's
    default, ``tools.pipeline.tracker_vlp_config()`` (since session 9 here: the joint fit with
    the AHRS's tilt at its own hop, ``TRACKER_VLP_HOP``; every estimator is fed the AHRS's
    gravity as the replay does, ``run_walk``, ``vlp.gated.run_gated_fusion``, and the gated
    pairs are left out of the joint fit); ``"two-stage"`` its two-stage set-up
    ``tracker_vlp_config("paper")`` at ``VLP_HOP`` (this experiment's receiver in sessions 4-8);
    ``"paper"`` the paper's ``VlpConfig()`` at ``VLP_HOP``."""
    from dataclasses import replace

    from vlp.config import VlpConfig

    if receiver in ("tracker", "two-stage"):
        from tools.pipeline import tracker_vlp_config

        if receiver == "tracker":
            return tracker_vlp_config()
        return replace(tracker_vlp_config("paper"), hop=VLP_HOP)
    if receiver == "paper":
        return VlpConfig(hop=VLP_HOP)
    from datasets.errors import ConfigError

    raise ConfigError(f"receiver must be one of {', '.join(RECEIVERS)}, got {receiver!r}")


def layout_size(poi_layout: str) -> int:
    """Number of POIs of a ``VlpConfig.poi_layout`` string."""
    if poi_layout == "paper3x3":
        return 9
    if poi_layout.startswith("grid:"):
        return int(poi_layout[5:]) ** 2
    nu, nv = (int(v) for v in poi_layout[7:].split("x"))
    return nu * nv


def default_gating(vlp_config):
    """The gate of ``fused_gated`` for a receiver: ``vlp.gated.tracker_gating`` over the
    receiver's own POIs (every one tracked and used: the gate drops pairs, not POIs)."""
    from vlp.gated import tracker_gating

    return tracker_gating(vlp_config.poi_layout, layout_size(vlp_config.poi_layout))


def shadow_gating(vlp_config):
    """``default_gating`` with the shadow-edge refit (``GatingConfig.shadow_refit``,
    ``vlp.shadow.refit_shadow_edges``: the POIs a predicted shadow edge crosses inside the window
    get their tones fitted with the predicted visibility, since the edge's DC step leaks into
    every LED bin of the POI); ``run(..., gating=shadow_gating(receiver_config()))``.  Not the
    experiment's default: it makes the gated VLP fixes better on every seed measured (0-5) but
    the fused track not on the held-out seeds (below, and seeds 4, 5).

    Session 6 (out/s6-shadow/SUMMARY.md; the experiment's per-seed ``run_walk``, calibrated paper
    room, the refit against the same gate without it, same tree): fused_gated horizontal p90 m /
    yaw p90 deg, tune seeds 0, 1: 0.219 / 4.52 and 0.220 / 1.85 (without: 0.223 / 5.28, 0.237 /
    3.19); held out 2, 3: 0.156 / 2.44 and 0.202 / 2.20 (0.143 / 2.25, 0.209 / 2.15: seed 2
    worse); median over 0-3 0.211 / 2.32 (0.216 / 2.72); more held-out seeds 4, 5
    (out/walks/paper-walk-4, -5): 0.240 / 4.49 and 0.193 / 2.38 (0.227 / 3.44, 0.194 / 2.47).
    vlp_gated over the walk, seeds 0-5: 0.479 / 0.522 / 0.380 / 0.348 / 0.433 / 0.403 m (without:
    0.528 / 0.577 / 0.502 / 0.419 / 0.506 / 0.521).  vlp_gated in the shadowed segment,
    seeds 0-5: 0.620 / 0.425 / 0.435 / 0.336 / 0.417 / 0.393 m (without: 0.706 / 0.577 / 0.499 /
    0.460 / 0.445 / 0.527; ungated vlp 0.770 / 1.251 / 0.510 / 0.710 / 0.762 / 0.728); the filter
    took 118-121 gated fixes per seed 0-3 (100-103 without).  Gate precision / recall pooled over
    0-3 0.959 / 0.943 (0.958 / 0.945 without: the refit runs after the gate's decisions)."""
    from dataclasses import replace

    return replace(default_gating(vlp_config), shadow_refit=True)


def filter_config():
    """The PDR-propagated filter of both fused estimators: the one ``refrec replay`` runs for a
    hand-held walk (``tools.pipeline.ReplayConfig().pdr_filter``: the tilt check against the
    AHRS within 20 deg, the fix heading with sigma floor 0.1 rad, ``fix_knots`` and, since
    session 4, the stop-aware walk model), so that ``fused`` is replay's estimator.  Session 3's
    figures (before the stop model): `refrec experiment shadow-walk --room
    out/demo/paper-room.yaml`, median over seeds 0-2, fused / fused_gated horizontal p90
    0.830 / 0.810 m without ``fix_knots``, 0.798 / 0.776 m with it (paper receiver)."""
    from tools.pipeline import ReplayConfig

    return ReplayConfig().pdr_filter


def room_with_fixtures(room, scenario: str):
    """``room`` with each LED's ``power`` / ``lambertian_m`` set to the simulator's hidden
    fixture values (``World.fixtures``): an oracle stand-in for ``refrec calibrate`` (its
    paper-calib run currently finds too few usable samples), so that the gating is measured on
    a VLP whose ranging model matches the fixtures (walls' bounce light still unmodelled)."""
    from dataclasses import replace

    from datasets.sim import World, load_scenario

    fx = World(load_scenario(scenario)).fixtures
    leds = tuple(replace(led, power=float(fx.power_factor[i]), lambertian_m=float(fx.lambertian_m[i]))
                 for i, led in enumerate(room.leds))
    return replace(room, leds=leds)


def _p90(x: np.ndarray) -> float | None:
    x = np.abs(np.asarray(x, float))
    x = x[np.isfinite(x)]
    return float(np.percentile(x, 90)) if len(x) else None


def _truth_heading(R: np.ndarray) -> np.ndarray:
    return np.arctan2(R[:, 1, 1], R[:, 0, 1])


def shadowed_mask(rec, t_ns: np.ndarray, *, poi_layout: str = "paper3x3") -> np.ndarray:
    """(N,) bool at ``t_ns``: the body (true pose) blocks >= 1 (POI of ``poi_layout``, LED) pair."""
    from datasets.sim.occlusion import body_cylinder, visibility
    from tools.evaluation.metrics import interpolate_positions, interpolate_rotations
    from vlp.joint import floor_points_from_pose
    from vlp.poi import layout_from_config
    from vlp.pose import undistort_pixels

    gt = rec.groundtruth
    cam = rec.camera
    lay = layout_from_config(poi_layout, 32, cam.resolution)
    uv = undistort_pixels(cam, lay.patch_centers_px)
    p = interpolate_positions(gt.t_ns, gt.p_m, t_ns)
    R = interpolate_rotations(gt.t_ns, gt.q_wxyz, t_ns)
    head = _truth_heading(R)
    leds = rec.room.led_positions_m
    out = np.zeros(len(t_ns), bool)
    for i in range(len(t_ns)):
        F, hit = floor_points_from_pose(cam, p[i], R[i], uv)
        cyl = body_cylinder(p[i], float(head[i]))
        F = F[hit]
        if not len(F):
            continue
        out[i] = any(np.any(visibility(F, L, (cyl,)) < 0.5) for L in leds)
    return out


def score(rec, traj, mask_fn=None) -> dict[str, Any]:
    """p90 horizontal [m] and yaw [deg] of ``traj`` overall and where ``mask_fn(t_ns)`` holds."""
    from tools.evaluation.metrics import estimator_errors, truth_from

    err = estimator_errors(truth_from(rec), traj)
    h = err.horizontal_m
    yaw = None if err.err_ypr_deg is None else err.err_ypr_deg[:, 0]
    out = {"n": int(len(h)), "horizontal_p90_m": _p90(h), "yaw_p90_deg": None if yaw is None else _p90(yaw)}
    if mask_fn is not None:
        m = mask_fn(err.assoc.t_ns)
        out["segment_n"] = int(np.sum(m))
        out["segment_horizontal_p90_m"] = _p90(h[m]) if np.any(m) else None
        out["segment_yaw_p90_deg"] = None if yaw is None or not np.any(m) else _p90(yaw[m])
    return out, err


def add_common_span(scores: dict, errs: dict, names: tuple[str, ...], mask_fn=None) -> None:
    """Add ``common_*`` p90s to ``scores[name]`` for ``names``, over the instants every one of
    them covers: a fused trajectory starts at its first accepted fix, so two of them can span
    different parts of the walk (on shadow-walk seed 0 ``fused_gated`` started 11 s before
    ``fused`` and was scored over its harder first seconds too)."""
    if not all(n in errs for n in names):
        return
    lo = max(int(errs[n].assoc.t_ns[0]) for n in names)
    hi = min(int(errs[n].assoc.t_ns[-1]) for n in names)
    for n in names:
        t = errs[n].assoc.t_ns
        m = (t >= lo) & (t <= hi)
        h = errs[n].horizontal_m
        yaw = None if errs[n].err_ypr_deg is None else errs[n].err_ypr_deg[:, 0]
        sc = scores[n]
        sc["common_n"] = int(np.sum(m))
        sc["common_horizontal_p90_m"] = _p90(h[m]) if np.any(m) else None
        sc["common_yaw_p90_deg"] = None if yaw is None or not np.any(m) else _p90(yaw[m])
        if mask_fn is not None:
            ms = m & mask_fn(t)
            sc["common_segment_horizontal_p90_m"] = _p90(h[ms]) if np.any(ms) else None


def gate_truth_scores(rec, run) -> dict[str, Any]:
    """Precision / recall of the gated pairs against the true body shadow per window: a pair is
    truly blocked when the body hides the LED from its floor point (true pose, window centre)
    at >= 3 of 5 instants of the window, truly clear at none; others are not scored."""
    from datasets.sim.occlusion import body_cylinder, visibility
    from tools.evaluation.metrics import interpolate_positions, interpolate_rotations
    from vlp.joint import floor_points_from_pose
    from vlp.poi import layout_from_config
    from vlp.pose import undistort_pixels

    gt = rec.groundtruth
    cam = rec.camera
    leds = rec.room.led_positions_m
    lay = layout_from_config(run.candidate_layout, 32, cam.resolution)
    uv_all = undistort_pixels(cam, lay.patch_centers_px)
    half = int(0.5e9 * 50 / cam.rate_hz)
    tp = fp = fn = 0
    for log in run.logs:
        if log.t_ns - half < gt.t_ns[0] or log.t_ns + half > gt.t_ns[-1]:
            continue
        ts = np.linspace(log.t_ns - half, log.t_ns + half, 5).astype(np.int64)
        p = interpolate_positions(gt.t_ns, gt.p_m, ts)
        R = interpolate_rotations(gt.t_ns, gt.q_wxyz, ts)
        uv = uv_all[log.poi_index]
        blocked = np.zeros(log.gated.shape)
        for j in range(5):
            F, _ = floor_points_from_pose(cam, p[j], R[j], uv)
            cyl = body_cylinder(p[j], float(_truth_heading(R[j:j + 1])[0]))
            blocked += np.column_stack([visibility(F, L, (cyl,)) < 0.5 for L in leds])
        tb, tc = blocked >= 3, blocked == 0
        tp += int(np.sum(log.gated & tb))
        fp += int(np.sum(log.gated & tc & (log.reason != "material")))
        fn += int(np.sum(~log.gated & tb))
    return {"true_positive": tp, "false_positive": fp, "false_negative": fn,
            "precision": tp / (tp + fp) if tp + fp else None, "recall": tp / (tp + fn) if tp + fn else None}


def resolve_ranging(rec_room, scenario: str, ranging: str, room_path: str | Path | None,
                    receiver: str = "tracker"):
    """(room, VlpConfig, label) for the experiment's ranging choice on ``receiver_config(receiver)``:
    ``room_path`` (a room.yaml calibrated by ``refrec calibrate``; ``VlpConfig`` then resolves to
    its calibration), else ``"oracle_fixtures"`` (nominal Lambertian with the simulator's fixture
    parameters, ``room_with_fixtures``) or ``"default"`` (calibration-free, the receiver's model,
    on the recording's room)."""
    from dataclasses import replace

    base = receiver_config(receiver)
    if room_path is not None:
        from datasets.recording import read_room_yaml

        return read_room_yaml(Path(room_path)), base, f"room:{Path(room_path).name}"
    if ranging == "oracle_fixtures":
        return room_with_fixtures(rec_room, scenario), replace(base, ranging="nominal", model="lambertian"), ranging
    if ranging == "default":
        return rec_room, base, ranging
    from datasets.errors import ConfigError

    raise ConfigError(f"ranging must be 'oracle_fixtures' or 'default' (or pass a room), got {ranging!r}")


def simulate_or_reuse(scenario: str, seed: int, duration_s: float | None, work: Path) -> tuple[Path, float]:
    """The recording folder ``work/<scenario>_s<seed>`` (``_d<duration>`` when cut), simulated
    unless it is already there (``refrec experiment ... --recordings DIR`` keeps them)."""
    from datasets.sim import simulate

    name = f"{scenario}_s{seed}" + ("" if duration_s is None else f"_d{duration_s:g}")
    rec_dir = Path(work) / name
    if (rec_dir / "mav0").is_dir() or (rec_dir / "room.yaml").is_file():
        return rec_dir, 0.0
    t0 = time.perf_counter()
    simulate(scenario, rec_dir, seed=seed, duration_s=duration_s)
    return rec_dir, time.perf_counter() - t0


def run_walk(scenario: str, seed: int, duration_s: float | None, work: Path, *, segment: str,
             out_dir: Path | None = None, keep: bool = False, ranging: str = "oracle_fixtures",
             room_path: str | Path | None = None, gating=None, receiver: str = "tracker") -> dict[str, Any]:
    """One seed of one scenario: simulate (or reuse ``work``'s folder), run the three
    estimators, score them.  ``ranging`` / ``room_path`` / ``receiver``: ``resolve_ranging``.
    ``gating``: a ``vlp.gated.GatingConfig`` (default ``default_gating`` of the receiver).  Both fused estimators are the
    PDR-propagated filter (``fusion.pdr_filter``) with default settings, the handheld default
    of ``refrec replay``, with the fix checks of ``filter_config``."""
    from datasets.recording import read_recording
    from fusion.pdr_filter import run_pdr_fused
    from vlp.estimator import run_vlp
    from vlp.gated import plausible_fix, run_gated_fusion

    rec_dir, t_sim = simulate_or_reuse(scenario, seed, duration_s, work)
    rec = read_recording(rec_dir)
    room, vcfg, ranging = resolve_ranging(rec.room, scenario, ranging, room_path, receiver)
    gcfg = gating or default_gating(vcfg)
    t0 = time.perf_counter()
    if vcfg.gravity_sigma_rad is not None:  # the joint receiver: fed the AHRS's tilt as in the replay
        from pdr.tracker import ahrs_attitude
        from tools.pipeline import run_camera_vlp

        vlp_traj, results = run_camera_vlp(rec, room, vcfg, attitude=ahrs_attitude(rec.imu))
    else:
        vlp_traj, results = run_vlp(rec, room=room, config=vcfg)
    fixes = [r.measurement for r in results if r.measurement is not None
             and (gcfg.room_margin_m is None or plausible_fix(r.measurement, room, gcfg.room_margin_m))]
    fused_res = run_pdr_fused(rec.imu, fixes, None, filter_config()) if fixes else None
    fused = fused_res.trajectory if fused_res is not None else None
    t_base = time.perf_counter() - t0
    t0 = time.perf_counter()
    gated = run_gated_fusion(rec, room, vcfg, filter_config(), gcfg)
    t_gated = time.perf_counter() - t0
    if segment == "shadow":
        mask_fn = lambda t: shadowed_mask(rec, t, poi_layout=vcfg.poi_layout)  # noqa: E731
    else:
        from tools.experiments.materials_walk import difficult_mask

        mask_fn = lambda t: difficult_mask(rec, t)  # noqa: E731
    out: dict[str, Any] = {"seed": seed, "recording": str(rec_dir), "duration_s": rec.duration_s, "ranging": ranging,
                           "receiver": receiver, "poi_layout": vcfg.poi_layout, "n_vlp_windows": len(results),
                           "n_vlp_accepted": len(fixes), "n_gated_windows": len(gated.results),
                           "n_gated_accepted": gated.n_fixes,
                           "runtime_s": {"simulate": t_sim, "baseline": t_base, "gated": t_gated},
                           "estimators": {}}
    errs = {}
    for name, traj in (("vlp", vlp_traj), ("fused", fused), ("vlp_gated", gated.vlp), ("fused_gated", gated.fused)):
        if traj is None or len(traj.t_ns) < 2:
            out["estimators"][name] = None
            continue
        s, e = score(rec, traj, mask_fn)
        out["estimators"][name] = s
        errs[name] = e
    add_common_span(out["estimators"], errs, ("fused", "fused_gated"), mask_fn)
    counts: dict[str, int] = {}
    for log in gated.logs:
        for k, v in log.counts().items():
            counts[k] = counts.get(k, 0) + v
    out["gated_pairs_by_reason"] = counts

    def _fix_reasons(res) -> dict[str, int] | None:
        if res is None:
            return None
        c: dict[str, int] = {}
        for log in res.logs:
            c[log.reason] = c.get(log.reason, 0) + 1
        return c

    out["filter_fix_reasons"] = {"fused": _fix_reasons(fused_res), "fused_gated": _fix_reasons(gated.filter_result)}
    if keep:
        out["_trajectories"] = {n: t for n, t in (("vlp", vlp_traj), ("fused", fused), ("vlp_gated", gated.vlp),
                                                  ("fused_gated", gated.fused)) if t is not None and len(t.t_ns) >= 2}
    if segment == "shadow":
        out["gate_vs_truth"] = gate_truth_scores(rec, gated)
    if out_dir is not None:
        from tools.evaluation.plots import plot_heatmap

        out_dir.mkdir(parents=True, exist_ok=True)
        out["heatmaps"] = {name: str(plot_heatmap(out_dir / f"{scenario}_s{seed}_{name}_heatmap.png", e, rec.room))
                           for name, e in errs.items()}
    return out


def summarise(per_seed: list[dict]) -> dict[str, Any]:
    """Median over seeds of each estimator's figures."""
    names = ("vlp", "fused", "vlp_gated", "fused_gated")
    keys = ("horizontal_p90_m", "yaw_p90_deg", "segment_horizontal_p90_m", "segment_yaw_p90_deg",
            "common_horizontal_p90_m", "common_yaw_p90_deg", "common_segment_horizontal_p90_m")
    out = {}
    for n in names:
        out[n] = {}
        for k in keys:
            v = [s["estimators"][n][k] for s in per_seed if s["estimators"].get(n) and s["estimators"][n].get(k) is not None]
            if v or not k.startswith("common_"):
                out[n][k] = float(np.median(v)) if v else None
    return out


def run(seed: int = 0, quick: bool = False, out_dir: str | Path | None = None,
        ranging: str = "oracle_fixtures", room_path: str | Path | None = None,
        recordings: str | Path | None = None, n_seeds: int = 3, gating=None,
        receiver: str = "tracker") -> dict[str, Any]:
    """The experiment as a JSON-able dict (module docstring).  ``quick``: one seed, 14 s.
    ``room_path``: a calibrated room.yaml (``resolve_ranging``); ``recordings``: a folder where
    the simulated recordings are kept and reused (default: a temporary folder); ``receiver``:
    ``receiver_config``."""
    receiver_config(receiver)  # a wrong name fails before any simulation
    gating = gating if gating is not None else default_gating(receiver_config(receiver))
    seeds = [seed] if quick else [seed + i for i in range(n_seeds)]
    duration = 14.0 if quick else None
    out_path = Path(out_dir) if out_dir is not None else None
    with tempfile.TemporaryDirectory(prefix="shadow_walk_") as tmp:
        work = Path(recordings) if recordings is not None else Path(tmp)
        per_seed = [run_walk("paper-walk", s, duration, work, segment="shadow", out_dir=out_path,
                             ranging=ranging, room_path=room_path, gating=gating, receiver=receiver)
                    for s in seeds]
    summary = summarise(per_seed)
    pooled = pool_gate_scores([s["gate_vs_truth"] for s in per_seed])
    fg, fu = summary["fused_gated"], summary["fused"]
    targets = {
        "fused_gated_horizontal_p90_le_0.20_m": _le(fg["horizontal_p90_m"], 0.20),
        "fused_gated_yaw_p90_le_3_deg": _le(fg["yaw_p90_deg"], 3.0),
        "shadowed_2x_better_than_without": (None if fg["segment_horizontal_p90_m"] is None or fu["segment_horizontal_p90_m"] is None
                                            else bool(2.0 * fg["segment_horizontal_p90_m"] <= fu["segment_horizontal_p90_m"])),
    }
    return {"experiment": "shadow-walk", "scenario": "paper-walk", "seeds": seeds, "quick": quick,
            "ranging": per_seed[0]["ranging"], "receiver": receiver, "vlp_hop": receiver_config(receiver).hop, "fused_filter": "pdr_filter",
            "gating": gating.to_dict(), "filter": filter_config().to_dict(),
            "summary_median_over_seeds": summary, "gate_vs_truth_pooled": pooled, "targets_met": targets,
            "per_seed": per_seed}


def pool_gate_scores(scores: list[dict]) -> dict[str, Any]:
    """``gate_truth_scores`` summed over seeds (precision / recall of the pooled pairs)."""
    tp = sum(s["true_positive"] for s in scores)
    fp = sum(s["false_positive"] for s in scores)
    fn = sum(s["false_negative"] for s in scores)
    return {"true_positive": tp, "false_positive": fp, "false_negative": fn,
            "precision": tp / (tp + fp) if tp + fp else None, "recall": tp / (tp + fn) if tp + fn else None}


def _le(v, limit):
    return None if v is None else bool(v <= limit)
