"""The replay driver: recording -> VLP / PDR measurements -> estimators -> trajectories.

This is the data flow of the README in one function, ``replay``.  It sequences library
calls only; observers (MCAP, rerun) are told about every stage and never steer it.

Estimators, by name:
- ``vlp``: VLP-only.  From the RefRec+ camera (``run_camera_vlp``: ``vlp.estimator.run_vlp``
  with the logs fed; from a log's POI means when it has them) when the recording has cam0,
  else the recording's own ``vlp0`` fixes (position-only).
- ``fused``: the error-state Kalman filter over the IMU with the VLP fixes as updates.
- ``pdr``: PDR-only, started from the first VLP fix (position, and yaw when the fix has
  attitude); without fixes, from the first waypoint or ground-truth sample (said in the log).
- ``smoothed``: offline Rauch-Tung-Striebel smoother over the same filter (replay only).

Motion presets (``ReplayConfig.preset``), i.e. what propagates the ``fused`` filter:
- ``handheld`` (default): a phone carried by a walker, PDR steps as the motion model
  (fusion.pdr_filter), robust to sparse or biased VLP fixes;
- ``handheld-imu``: the strapdown ESKF (fusion.run) with zero-velocity and PDR step-speed
  pseudo-measurements, for good IMUs and frequent, accurate fixes;
- ``cart``: the strapdown ESKF for the OB_GINS_VLP cart of ../shared/data (planar wheeled
  motion, non-holonomic and zero-velocity updates, that dataset's start heading; see
  tools.real_vlp_eval.cart_config).
"""
from __future__ import annotations

import contextlib
import json
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from datasets.errors import ConfigError, RefrecError
from datasets.frames import euler_ypr_from_matrix
from datasets.records import PoseMeasurement, Recording, Room, Trajectory
from tools.vlp_presets import TRACKER_VLP_HOP, TWO_STAGE_VLP_HOP, tracker_vlp_config  # noqa: F401 (re-exported)
from tools.replay_config import (  # noqa: F401 (re-exported: the replay's configuration)
    DEFAULT_ESTIMATORS,
    ESTIMATORS,
    FUSED_MODELS,
    FUSED_VLP,
    HANDHELD_ANALYSED_NOISE,
    HANDHELD_FIX_HEADING_SIGMA_FLOOR_RAD,
    HANDHELD_MAX_TILT_ERROR_DEG,
    HANDHELD_STOP_RAMP_GAIN,
    MOTIONS,
    ReplayConfig,
    dataclass_from_dict,
)


@dataclass
class ReplayResult:
    trajectories: dict[str, Trajectory]
    measurements: list[PoseMeasurement]
    vlp_results: list[Any]
    fused: Any | None
    pdr: Any | None
    config: dict[str, Any]
    notes: list[str]
    timings_s: dict[str, float] = field(default_factory=dict)  # wall seconds per stage (observers excluded)
    cpu_s: dict[str, float] = field(default_factory=dict)  # process CPU seconds per stage, likewise


class Stopwatch:
    """Wall (``perf_counter``) and process CPU (``process_time``) seconds added up per stage."""

    def __init__(self) -> None:
        self.wall_s: dict[str, float] = {}
        self.cpu_s: dict[str, float] = {}

    def add(self, stage: str, wall_s: float, cpu_s: float) -> None:
        self.wall_s[stage] = self.wall_s.get(stage, 0.0) + wall_s
        self.cpu_s[stage] = self.cpu_s.get(stage, 0.0) + cpu_s

    @contextlib.contextmanager
    def time(self, stage: str):
        """Times the ``with`` block into ``stage``."""
        start, cpu = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.add(stage, time.perf_counter() - start, time.process_time() - cpu)


def poi_settings(vlp_config: Any, bits: int) -> dict[str, Any]:
    """What a frame's POI means depend on besides the frame (``refrec.PoiIntensities``)."""
    return {"poi_layout": str(vlp_config.poi_layout), "poi_size_px": int(vlp_config.poi_size_px),
            "linearize": bool(vlp_config.linearize), "bits": int(bits)}


def logged_poi_intensities(frames: Any, vlp_config: Any) -> np.ndarray | None:
    """The (T, P) POI means a log carries for these frames, when they were taken with the POI
    settings of ``vlp_config`` (then VLP from them is VLP from the frames, bit for bit); None
    when the frames themselves must be decoded.  A ConfigError when they would be needed but
    the log does not keep every frame."""
    means = getattr(frames.loader, "poi_intensities", None)
    if means is None:
        return None
    logged = dict(frames.loader.poi_layout or {})
    if all(logged.get(k) == v for k, v in poi_settings(vlp_config, logged.get("bits", 0)).items()):
        return means
    if all(frames.loader.available(i) for i in range(len(frames))):
        return None
    wanted = poi_settings(vlp_config, logged.get("bits", 0))
    raise ConfigError(f"{frames.loader.source}: the log keeps every frame's POI means for "
                      f"{_describe_poi(logged)} but not every raw frame, and this replay asks for "
                      f"{_describe_poi(wanted)}; replay it with the logged VLP POI settings")


def _describe_poi(s: dict[str, Any]) -> str:
    return f"poi_layout={s.get('poi_layout')}, poi_size_px={s.get('poi_size_px')}, linearize={s.get('linearize')}"


def _vlp_estimator(room: Room, camera: Any, vlp_config: Any):
    from vlp.estimator import VlpEstimator

    return VlpEstimator(room, camera, vlp_config)


def run_camera_vlp(rec: Recording, room: Room, vlp_config: Any, *, observer: Any | None = None,
                   progress: bool = False, stopwatch: Stopwatch | None = None,
                   attitude: Any | None = None) -> tuple[Trajectory, list[Any]]:
    """``vlp.estimator.run_vlp`` with the logs fed: every decoded frame goes to
    ``observer.on_frame`` (the writers' previews and raw copies, so nothing is decoded twice),
    its POI means to ``observer.on_poi_intensities``, each result to ``on_vlp_result``.

    Frames from a log that keeps POI means (``logged_poi_intensities``) are not decoded: the
    estimator gets the logged means, the same numbers the frames gave, so the estimates are
    identical (the writers then make their previews from the log's raw frames at ``close``).
    A frame no observer wants whole (``observer.wants_frame``: the writers take one in 10 for
    previews) is decoded only on the rows of the estimator's POIs when the loader can
    (``accepts_rows``, a recording folder's PNGs): the POI means are the same numbers, bit for
    bit (``datasets.png``; a test compares the estimates), and ``on_frame`` is not called.
    ``stopwatch`` gets the ``decode`` and ``vlp`` seconds (observer time excluded).

    ``attitude`` (``pdr.heading.Attitude``, any yaw reference; used when
    ``vlp_config.gravity_sigma_rad`` is set): before each frame the estimator is told the
    gravity direction at the centre of the window the frame closes and how far the phone turned
    over it (``vlp.estimator.tilt_instants_ns``, ``window_tilt_inputs``; the attitude of the
    first IMU sample at or after each instant, as the live tracker reads its online AHRS).
    """
    import time

    from vlp.estimator import trajectory_from_results

    frames = rec.frames
    est = _vlp_estimator(room, rec.camera, vlp_config)
    logged = logged_poi_intensities(frames, vlp_config)
    indices = range(len(frames))
    if progress:
        from tqdm import tqdm

        indices = tqdm(indices, desc="vlp", unit="frame")
    results: list[Any] = []
    decode_s = vlp_s = decode_cpu = vlp_cpu = 0.0
    clock, cpu_clock = time.perf_counter, time.process_time
    layout: dict[str, Any] | None = None
    if logged is not None:
        layout = dict(frames.loader.poi_layout)
    poi_rows = _poi_rows(est) if logged is None and getattr(frames.loader, "accepts_rows", False) else None
    wants = None if observer is None else getattr(observer, "wants_frame", lambda t: True)
    up = turned = None
    if attitude is not None and vlp_config.gravity_sigma_rad is not None and len(attitude):
        from vlp.estimator import tilt_instants_ns, window_tilt_inputs

        instants = tilt_instants_ns(frames.t_ns, vlp_config.window_frames, rec.camera.rate_hz)
        up, turned = window_tilt_inputs(*(attitude.at_sample(t) for t in instants))
    for i in indices:
        t_ns = int(frames.t_ns[i])
        if up is not None:
            est.set_gravity(up[i], vlp_config.gravity_sigma_rad, float(turned[i]))
        whole = poi_rows is None or (wants is not None and wants(t_ns))
        start, start_cpu = clock(), cpu_clock()
        if logged is not None:
            frame = None  # (a log's previews: the writers' close)
        else:
            frame = frames.load(i) if whole else frames.loader(i, rows=poi_rows)
        decoded, decoded_cpu = clock(), cpu_clock()
        r = est.push(t_ns, frame) if logged is None else est.push_intensities(t_ns, logged[i])
        decode_s += decoded - start
        decode_cpu += decoded_cpu - start_cpu
        vlp_s += clock() - decoded
        vlp_cpu += cpu_clock() - decoded_cpu
        if observer is not None:
            if frame is not None and whole:
                observer.on_frame(t_ns, frame)
            if layout is None:
                layout = poi_settings(vlp_config, 8 if frame.dtype == np.uint8 else 16)
            observer.on_poi_intensities(t_ns, est.last_poi_means, layout)
        if r is not None:
            results.append(r)
            if observer is not None:
                observer.on_vlp_result(r)
    if stopwatch is not None:
        stopwatch.add("decode", decode_s, decode_cpu)
        stopwatch.add("vlp", vlp_s, vlp_cpu)
    return trajectory_from_results(results), results


def _poi_rows(est: Any) -> np.ndarray | None:
    """The frame rows the estimator's POI means read (``vlp.intensity.poi_means``: the
    layout's patches ``rows`` x ``cols``); None (decode whole frames) unless the estimator
    takes a frame exactly as ``vlp.estimator.VlpEstimator`` does (a subclass that looks at
    more of the frame, e.g. ``vlp.gated``'s floor materials, gets whole frames)."""
    from vlp.estimator import VlpEstimator

    kind = type(est)
    if kind.push is not VlpEstimator.push or getattr(kind, "_intensities", None) is not VlpEstimator._intensities:
        return None
    layout = getattr(est, "layout", None)
    if layout is None or not hasattr(layout, "rows"):
        return None
    return np.unique(np.concatenate([np.arange(int(v0), int(v1)) for v0, v1 in layout.rows]))


def fixes_from_vlp0(rec: Recording, default_sigma_m: float) -> list[PoseMeasurement]:
    """The recording's external VLP fixes as position-only measurements (sigma default where unknown)."""
    from fusion.run import fixes_from_vlp

    return fixes_from_vlp(rec.vlp, default_sigma_m=default_sigma_m)


def trajectory_from_fixes(fixes: list[PoseMeasurement], name: str = "vlp") -> Trajectory:
    t = np.array([f.t_ns for f in fixes], dtype=np.int64)
    p = np.array([f.p_m for f in fixes], dtype=float).reshape(-1, 3)
    if fixes and all(not f.position_only for f in fixes):
        from scipy.spatial.transform import Rotation

        q_xyzw = Rotation.from_matrix(np.array([f.R_world_from_body for f in fixes])).as_quat()
        q = q_xyzw[:, [3, 0, 1, 2]]
    else:
        q = None
    cov = np.array([f.cov[:3, :3] for f in fixes]).reshape(-1, 3, 3)
    return Trajectory(name, t, p, q, cov)


def _pdr_start(rec: Recording, fixes: list[PoseMeasurement], notes: list[str]) -> tuple[np.ndarray, float]:
    if fixes:
        first = fixes[0]
        if first.R_world_from_body is not None:
            return first.p_m, float(euler_ypr_from_matrix(first.R_world_from_body)[0])
        notes.append("pdr: started at the first VLP fix; the fix has no attitude, so the start heading is 0 rad")
        return first.p_m, 0.0
    if rec.waypoints is not None and len(rec.waypoints):
        notes.append("pdr: no VLP fixes; started at the first waypoint with heading 0 rad (align before scoring)")
        p = rec.waypoints.p_m[0].copy()
        p[2] = 0.0 if np.isnan(p[2]) else p[2]
        return p, 0.0
    if rec.groundtruth is not None and len(rec.groundtruth):
        notes.append("pdr: no VLP fixes; started at the first ground-truth pose")
        from datasets.frames import rotation_from_wxyz

        R = rotation_from_wxyz(rec.groundtruth.q_wxyz[0]).as_matrix()
        return rec.groundtruth.p_m[0], float(euler_ypr_from_matrix(R)[0])
    notes.append("pdr: no fix, waypoint or truth to start from; started at the origin with heading 0 rad")
    return np.zeros(3), 0.0


def held_to_imu_end(pdr_result: Any, imu_t_ns: np.ndarray) -> Trajectory:
    """The `pdr` estimator's track: ``run_pdr``'s (the start at the first IMU sample, then one row
    per step) with a last row at the last IMU sample when that is after the last step, position
    held and the AHRS attitude there.  A step-based track's position after its last step is that
    step's (the walker stands), so a waypoint tapped after the last step is scored too
    (`refrec evaluate` scores only inside an estimate's time span)."""
    traj = pdr_result.trajectory
    t_end = int(imu_t_ns[-1])
    if len(traj) == 0 or t_end <= int(traj.t_ns[-1]):
        return traj
    q = None
    if traj.q_wxyz is not None:
        q = np.vstack([traj.q_wxyz, np.asarray(pdr_result.attitude.q_wxyz, float)[-1:]])
    return Trajectory(traj.name, np.append(np.asarray(traj.t_ns, np.int64), t_end),
                      np.vstack([traj.p_m, traj.p_m[-1:]]), q,
                      None if traj.cov_p is None else np.concatenate([traj.cov_p, traj.cov_p[-1:]]))


def _first_fix_pdr(rec: Recording, fixes: list[PoseMeasurement], config: ReplayConfig) -> Any | None:
    """``run_pdr`` from the first fix (``_pdr_start``: the `pdr` estimator's own run), shared with
    the `fused` filter (``run_pdr_fused(pdr_run=...)``: its tilt check and start run), so the AHRS
    runs once for both; None when the first fix is not the earliest (the filter then starts its own)."""
    from pdr.tracker import run_pdr

    if not fixes or any(int(f.t_ns) < int(fixes[0].t_ns) for f in fixes):
        return None
    start_p, start_yaw = _pdr_start(rec, fixes, [])
    return run_pdr(rec.imu, start_p, start_yaw, config.pdr)


class _MeansTap:
    """Observer shim for ``run_camera_vlp``: keeps every frame's POI means (for the aided loop's
    second VLP pass over the same frames, without decoding them again) and forwards every call
    to ``inner`` (none when ``inner`` is None)."""

    def __init__(self, inner: Any | None) -> None:
        self.inner = inner
        self.means: list[np.ndarray] = []

    def on_poi_intensities(self, t_ns: int, means: np.ndarray, layout: dict) -> None:
        self.means.append(np.array(means, float))
        if self.inner is not None:
            self.inner.on_poi_intensities(t_ns, means, layout)

    def wants_frame(self, t_ns: int) -> bool:
        """Whole frames only for ``inner`` (the means need the POI rows alone)."""
        if self.inner is None:
            return False
        return bool(getattr(self.inner, "wants_frame", lambda t: True)(t_ns))

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or self.inner is None:
            if name.startswith("_"):
                raise AttributeError(name)
            return lambda *args, **kwargs: None
        return getattr(self.inner, name)


def run_aided_fused(rec: Recording, config: ReplayConfig, poi_means: np.ndarray) -> Any:
    """The `fused` estimator with its VLP in the filter's loop (``ReplayConfig.fused_vlp``
    "aided" or "loop"): ``vlp.gated.run_gated_fusion`` over the frames' POI means (the
    tracker's layout, no pair gating) with ``aided=config.aided`` ("aided") or the unaided solve
    ("loop"), the same PDR-propagated filter ``config.pdr_filter``.  Returns the filter's
    ``PdrFusedResult`` (trajectory "fused", fix logs).

    "loop" differs from "unaided" only in dropping fixes outside the room
    (``vlp.gated.plausible_fix``; no effect on the walks below) and in costing a second VLP pass.
    Measured before the tracker's VLP dropped its warm start (docs/walks.md commands with ``--config``
    ``{"fused_vlp": "loop"}``, horizontal p90 m / yaw p90 deg, paper-walk seeds 1, 2, 3): 0.476 /
    4.59, 0.422 / 2.37, 0.484 / 5.92 against "unaided" 0.477 / 4.28, 0.607 / 2.50, 0.599 / 10.21;
    the warm start alone explained it, hence ``tracker_vlp_config``'s ``floor_warm_start=False``.
    "aided": 0.505 / 4.79, 0.623 / 3.46, 0.651 / 4.85 (its fixes' errors persist for seconds and
    follow the filter's own prediction)."""
    from fusion.pdr_filter import PdrFusedResult
    from vlp.gated import GatingConfig, run_gated_fusion

    from dataclasses import replace

    gating = GatingConfig(candidate_layout=str(config.vlp.poi_layout), n_select=max(4, poi_means.shape[1]),
                          predict=False, materials=False)
    # the loop's estimators solve two-stage (and the aided fit), as before session 9: without the
    # gravity feed and the window-turn limit that run_gated_fusion applies for the joint fit
    vlp_config = (replace(config.vlp, method="paper", gravity_sigma_rad=None, max_window_rotation_rad=None)
                  if config.vlp.method == "joint" else config.vlp)
    run = run_gated_fusion(rec, rec.room, vlp_config, config.pdr_filter, gating, pdr_config=config.pdr,
                           aided=config.aided if config.fused_vlp == "aided" else None, poi_means=poi_means,
                           name="fused")
    if run.filter_result is None:
        return PdrFusedResult(run.fused, np.zeros(0, np.int64), np.zeros((0, 4)), ())
    return run.filter_result


GATE_TOPIC = "/vlp/gate"  # the pair gate's decisions per window (``gate_message``), on_message


def gate_message(log: Any) -> dict[str, Any]:
    """One window's pair-gate decisions (``vlp.shadow.GateLog``) as logged on ``GATE_TOPIC``:
    the candidate POIs used, every gated (POI, LED) pair with its reason, the count per reason."""
    return {"poi_index": [int(i) for i in log.poi_index],
            "pairs": [[poi, led, reason] for poi, led, reason in log.pairs()],
            "counts": log.counts()}


def run_gated_fused(rec: Recording, config: ReplayConfig, observer: Any | None = None) -> tuple[Any, Any]:
    """The `fused` estimator with its VLP gated in the filter's loop (``ReplayConfig.fused_vlp``
    "gated"): ``vlp.gated.run_gated_fusion`` on the recording's frames with the replay's VLP
    receiver (the joint fit with the AHRS's tilt by default), the pair gate ``config.gate``
    (``tools.gate_presets``) and the same PDR-propagated filter ``config.pdr_filter``; the
    experiments' ``fused_gated``.  Every window's gate decisions go to
    ``observer.on_message(GATE_TOPIC, ...)``.  Returns (the filter's ``PdrFusedResult``, the
    ``GatedRun``).  A log's POI means are not enough: the floor-material classifier reads the
    frames."""
    from fusion.pdr_filter import PdrFusedResult
    from tools.gate_presets import gating_preset
    from vlp.gated import run_gated_fusion

    loader = rec.frames.loader
    if getattr(loader, "poi_intensities", None) is not None and not all(loader.available(i) for i in range(len(rec.frames))):
        raise ConfigError(f"{loader.source}: fused_vlp 'gated' reads every camera frame; this log keeps the POI "
                          "means but not every raw frame: replay the recording folder instead (or log with --raw-every 1)")
    run = run_gated_fusion(rec, rec.room, config.vlp, config.pdr_filter, gating_preset(config.gate, config.vlp),
                           pdr_config=config.pdr, name="fused")
    if observer is not None:
        for log in run.logs:
            observer.on_message(GATE_TOPIC, int(log.t_ns), gate_message(log))
    if run.filter_result is None:
        return PdrFusedResult(run.fused, np.zeros(0, np.int64), np.zeros((0, 4)), ()), run
    return run.filter_result, run


def log_pdr_fused(observer: Any, fused: Any) -> None:
    """The PDR-propagated filter's gating decisions, one ``on_filter`` per fix (NIS, threshold,
    accepted, reason; the state is the filter's pose at the first sample at or after the fix)."""
    traj = fused.trajectory
    if not len(traj):
        return
    for log in getattr(fused, "logs", ()):
        j = int(np.clip(np.searchsorted(traj.t_ns, int(log.t_ns)), 0, len(traj) - 1))
        state: dict[str, Any] = {"t_ns": int(traj.t_ns[j]), "p_m": traj.p_m[j]}
        if traj.q_wxyz is not None:
            state["q_wxyz"] = traj.q_wxyz[j]
        observer.on_filter(int(log.t_ns), state, None if traj.cov_p is None else traj.cov_p[j], None,
                           float(log.nis), bool(log.accepted), str(log.reason), threshold=float(log.threshold))


def replay(rec: Recording, config: ReplayConfig | None = None, *, room: Room | None = None,
           observer: Any | None = None, progress: bool = False, vlp_cache: dict | None = None) -> ReplayResult:
    """Run the configured estimators over one recording.

    ``room`` overrides the recording's room.yaml (e.g. a calibrated copy from
    `refrec calibrate`).  ``observer`` (tools.logs) is told about every stage.  The result's
    ``timings_s`` / ``cpu_s`` hold the wall / CPU seconds of each stage (decode, vlp, fused,
    smoothed, pdr), observer calls excluded.

    ``vlp_cache``: a dict the caller keeps across replays of the same recording object (e.g.
    ``tools.sweep`` over filter settings).  The camera VLP's results are stored in it under the
    configuration they depend on (``config.vlp``, and ``config.pdr`` when the AHRS feeds the
    tilt) with the room and recording objects, and reused by a later replay whose inputs are
    the same.  The VLP is deterministic, so the estimates are those of a fresh run.  It is not
    used with an observer or the aided loop, which need every frame's POI means.
    """
    config = config or ReplayConfig()
    notes: list[str] = []
    watch = Stopwatch()
    rec_given = rec  # (the cache's identity: the copy below is new at every call)
    if room is not None and room is not rec.room:
        from dataclasses import replace

        rec = replace(rec, room=room)  # the log then carries the room the estimates used
    room = rec.room
    trajectories: dict[str, Trajectory] = {}
    vlp_results: list[Any] = []
    fused = pdr_result = pdr_first = None
    if observer is not None:
        observer.on_config(config.to_dict())
        observer.on_recording(rec)

    if rec.camera is not None and rec.frames is not None and len(rec.frames):
        if room is None:
            raise RefrecError(f"{rec.path}: a recording with cam0 needs room.yaml")
        tap = (_MeansTap(observer) if (config.fused_vlp in ("aided", "loop") and "fused" in config.estimators)
               else None)
        gravity = config.vlp.gravity_sigma_rad is not None and rec.imu is not None and len(rec.imu) > 1
        key = hit = None
        if vlp_cache is not None and observer is None and tap is None:
            key = (id(rec_given), id(room), json.dumps([asdict(config.vlp), asdict(config.pdr) if gravity else None],
                                                       sort_keys=True, default=repr))
            hit = vlp_cache.get(key)  # (the entry holds the recording and the room: their ids stay theirs)
        if hit is not None:
            vlp_traj, vlp_results = hit[2], hit[3]
        else:
            attitude = None
            if gravity:
                from pdr.tracker import ahrs_attitude

                with watch.time("ahrs"):
                    attitude = ahrs_attitude(rec.imu, config.pdr)
            vlp_traj, vlp_results = run_camera_vlp(rec, room, config.vlp, observer=tap or observer, progress=progress,
                                                   stopwatch=watch, attitude=attitude)
            if key is not None:
                vlp_cache[key] = (rec_given, room, vlp_traj, vlp_results)
        fixes = [r.measurement for r in vlp_results if getattr(r, "measurement", None) is not None]
        source = "cam0"
    elif rec.vlp is not None:
        fixes = fixes_from_vlp0(rec, config.fusion.default_position_sigma_m)
        vlp_traj = trajectory_from_fixes(fixes)
        source = "vlp0"
    else:
        fixes, vlp_traj, source = [], None, None
        notes.append("no cam0 and no vlp0: there are no VLP fixes (vlp and fused estimators need them)")

    if "vlp" in config.estimators and vlp_traj is not None:
        trajectories["vlp"] = Trajectory("vlp", vlp_traj.t_ns, vlp_traj.p_m, vlp_traj.q_wxyz, vlp_traj.cov_p)
    if "fused" in config.estimators:
        if not fixes:
            notes.append("fused: skipped, no VLP fixes to initialise from")
        elif config.fused_model == "pdr":
            from fusion.pdr_filter import run_pdr_fused

            with watch.time("fused"):
                if source == "cam0" and config.fused_vlp == "gated":
                    fused, gated_run = run_gated_fused(rec, config, observer)
                    notes.append(f"fused: VLP gated in the filter's loop (gate {config.gate}), "
                                 f"{gated_run.n_fixes} fixes to the filter")
                elif source == "cam0" and config.fused_vlp != "unaided":
                    fused = run_aided_fused(rec, config, np.asarray(tap.means, float))
                    notes.append(f"fused: VLP in the filter's loop ({config.fused_vlp}), "
                                 f"{len(fused.logs) - 1} fixes to the filter")
                else:  # the smoothed estimator from the same filter run
                    pdr_first = _first_fix_pdr(rec, fixes, config)
                    fused = run_pdr_fused(rec.imu, fixes, config.pdr, config.pdr_filter,
                                          with_smoothed="smoothed" in config.estimators, pdr_run=pdr_first)
            if observer is not None:
                log_pdr_fused(observer, fused)
            trajectories["fused"] = fused.trajectory
        else:
            from fusion.run import run_fused

            with watch.time("fused"):
                fused = run_fused(rec.imu, rec.imu_model, fixes, config.fusion)
            if observer is not None:
                observer.on_fused_result(fused)
            trajectories["fused"] = fused.trajectory
    if "smoothed" in config.estimators and fixes and config.fused_model == "pdr":
        # the PDR-propagated filter's RTS smoother (``PdrFilterConfig.smoother``, whole run; the
        # strapdown smoother below diverges on a handheld walk: 302 m p90 on the demo walk),
        # from the fused run when it ran unaided, else from its own run
        from fusion.pdr_filter import run_pdr_fused

        smoothed_pdr = getattr(fused, "smoothed", None)
        if smoothed_pdr is None:
            with watch.time("smoothed"):
                smoothed_pdr = run_pdr_fused(rec.imu, fixes, config.pdr, config.pdr_filter, with_smoothed=True).smoothed
        trajectories["smoothed"] = smoothed_pdr
    elif "smoothed" in config.estimators and fixes:
        from fusion.smoother import run_smoothed

        with watch.time("smoothed"):
            smoothed, _ = run_smoothed(rec.imu, rec.imu_model, fixes, config.fusion)
        trajectories["smoothed"] = Trajectory("smoothed", smoothed.t_ns, smoothed.p_m, smoothed.q_wxyz, smoothed.cov_p)
    if "pdr" in config.estimators:
        from pdr.tracker import run_pdr

        with watch.time("pdr"):
            start_p, start_yaw = _pdr_start(rec, fixes, notes)
            # the `fused` filter's start run when it made one: the same call (``_first_fix_pdr``)
            pdr_result = pdr_first if pdr_first is not None else run_pdr(rec.imu, start_p, start_yaw, config.pdr)
        trajectories["pdr"] = held_to_imu_end(pdr_result, rec.imu.t_ns)
        if len(pdr_result.trajectory) <= 1:
            span_s = (int(rec.imu.t_ns[-1]) - int(rec.imu.t_ns[0])) * 1e-9
            notes.append(f"pdr: no step detected in {span_s:.1f} s of IMU (a cart, or a phone at rest?): "
                         "the PDR-only track stands at its start")
        if observer is not None:
            observer.on_pdr_result(pdr_result)
    if observer is not None:
        for name, traj in trajectories.items():
            observer.on_trajectory(name, traj)
    if source:
        notes.append(f"VLP fixes from {source}: {len(fixes)}")
    return ReplayResult(trajectories, fixes, vlp_results, fused, pdr_result, config.to_dict(), notes,
                        watch.wall_s, watch.cpu_s)
