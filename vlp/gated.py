"""VLP with shadow-aware pair gating and floor-material awareness, fed by the filter (issue 5).

``GatedVlpEstimator`` extends ``vlp.estimator.VlpEstimator`` without changing it: the sliding
DFT runs over a *candidate* layout (``GatingConfig.candidate_layout``: the paper grid by
default, a denser ``"grid:5"`` for placement), and ``estimate`` (called by the base class's
``push`` once per hop) then

1. asks ``predictor(t_ns) -> (p_m, R_world_from_body) | None`` (the filter's pose) for the pose at
   ``window_samples`` instants of the window, places the body model at each and ray-casts every
   (candidate floor point, LED) pair (``vlp.shadow.blocked_fraction``);
2. picks ``n_select`` candidates away from the predicted shadows (``vlp.shadow.place_pois``); all
   candidates' spectra are tracked, so the choice applies to the window being estimated;
3. flags the pairs the body model missed (``ratio`` / ``drop`` / ``residual``, off by default:
   on walks they gate mostly clear pairs, ``GatingConfig``): per-POI ratios against the model at
   the predicted floor points (or against the other POIs without a pose), sudden drops per pair,
   whitened residuals against the amplitudes predicted from the pose; material gating
   (``vlp.materials``);
4. removes every gated pair (amplitude set to 0, which ``vlp.floorpoint.amplitude_weights``
   weights 0) and inflates the amplitude std of down-weighted floors, then calls ``_solve``
   on the selected POIs: the pure ``vlp.estimator.estimate_from_amplitudes``, or, in
   ``vlp.aided.AidedVlpEstimator``, the tracker-aided motion-aware fit.

The gate's decisions are kept per window in ``GateLog`` (``last_log`` / ``logs``).

``run_gated_fusion`` runs VLP and the PDR-propagated filter (``fusion.pdr_filter.PdrFilter``,
steppable) in one loop: the filter is fed the PDR steps up to each frame's arrival, the frame is
pushed, and the estimator's predictor (``FilterPredictor``) asks the filter for its pose at the
requested instants (all in the past: a window describes its centre, half a window before it
arrives); a new fix is applied at its own time by the filter's rollback.  Before the filter has
started (no fix yet) there is no prediction, and only the pose-free ratio and drop tests run.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from datasets.errors import ConfigError, RefrecError
from datasets.records import CameraModel, Recording, Room, Trajectory

from .config import VlpConfig
from .estimator import (VlpEstimator, VlpResult, estimate_from_amplitudes, trajectory_from_results, window_checked,
                        window_times_ns, within_room)
from .joint import floor_points_from_pose
from .spectrum import amplitude_noise, amplitudes, oldest_first
from .shadow import (BodyModel, DropTracker, GateLog, ShadowConfig, blocked_instants, combine_reasons, confirm_predicted,
                     pair_deviation, place_pois, ratio_outliers, refit_shadow_edges, residual_outliers,
                     unit_gain_log_model, visibility_profiles)

Predictor = Callable[[int], "tuple[np.ndarray, np.ndarray] | None"]


@dataclass(frozen=True)
class GatingConfig:
    """Switches and sizes of the gate (``vlp.shadow.ShadowConfig`` holds the thresholds).

    - ``candidate_layout``: POIs whose spectra are tracked (a ``VlpConfig.poi_layout``),
      ``n_select`` of them used per window (``place``); with ``place`` False the first
      ``n_select`` of the layout.
      Defaults: the paper's 3 x 3 grid, no placement and no detrending, because on the shadowed
      lane of ``tests/test_gating_walk.py`` (seed 3, 2-4 s) the median floor-point error was
      0.45 m with pair gating alone, 0.63 m with ``grid:5`` + ``place`` + ``detrend_order=2``
      and 0.60 m without any gating (placement picks far image corners; see the report).
    - ``predict`` / ``ratio`` / ``drop`` / ``residual``: the detectors of ``vlp.shadow``.
      Default: the body-model prediction only.  On shadow-walk (paper-walk seeds 0-2,
      calibrated room, scored against the true body) the pose-free detectors gated mostly clear
      pairs (seed 0, precision by first reason: ratio 0.02, drop 0.11, residual 0.00; the
      prediction 0.52): a walking window smears each POI's floor point over ~1 m, which breaks
      the per-POI LED-ratio model they were tuned on (static windows: 0.98 / 1.00).  With the
      prediction only: gate precision 0.50-0.56, fused_gated p90 0.93 m / 8.7 deg against
      0.97 m / 10.7 deg with every detector (docs/experiments.md).
    - ``materials``: classify each POI's floor and gate / down-weight (``vlp.materials``).
    - ``shadow_refit``: after the gate's decisions, the POIs a predicted shadow edge crosses inside
      the window get their tones refitted with the predicted visibility in the model
      (``vlp.shadow.refit_shadow_edges``): the edge is a step of the POI's DC level whose leakage
      (~1/q) corrupts every LED of the POI, not only the blocked pair.  Off by default
      (``tools.experiments.shadow_walk.shadow_gating`` turns it on; figures there: better gated
      VLP fixes on shadow-walk seeds 0-5, not a better fused track on the held-out seeds).
    - ``placement``: per window, the candidates whose floor patch stays in one floor zone over
      the window at the predicted poses (``vlp.placement.ZonePlacer``; replaces ``n_select`` /
      ``place``).  Off by default (materials-walk figures: ``tools.experiments.materials_walk.
      placement_gating``).
    - ``max_prediction_sigma_m`` / ``prediction_hold_s``: ``run_gated_fusion``'s
      ``FilterPredictor``.

    These defaults are the paper-grid study's; ``tracker_gating`` is the gate for the tracker's
    15 spread POIs (``tools.pipeline.tracker_vlp_config``), which shadow-walk and
    materials-walk use since session 4.
    """

    candidate_layout: str = "grid:3"
    n_select: int = 9
    predict: bool = True
    ratio: bool = False
    drop: bool = False
    residual: bool = False
    place: bool = False
    materials: bool = True
    shadow: ShadowConfig = field(default_factory=ShadowConfig)
    material: object | None = None  # vlp.materials.MaterialConfig (default when None)
    detrend_order: int = 0  # polynomial in time fitted with the tones (0 = the base spectrum)
    # POIs a predicted shadow edge crosses inside the window: tones refitted with the predicted
    # visibility in the model (``vlp.shadow.refit_shadow_edges``; off by default,
    # ``tools.experiments.shadow_walk.shadow_gating`` turns it on)
    shadow_refit: bool = False
    # floor edges inside a window (a POI's albedo stepping between materials): a
    # ``vlp.edges.EdgeConfig`` (corrected or dropped, ``GatedVlpEstimator.spectrum``), None = off
    floor_edges: object | None = None
    # (target RMS px, min POIs): a rejected two-stage pose is solved again without its worst POIs
    # (``vlp.edges.robust_floor_pose``); None = off
    robust_pnp: tuple[float, int] | None = None
    # a pose is accepted only from at least this many POIs (None = any the fit accepts: 4) and with
    # its height in this range (m, None = any): on materials-walk most of the gated loop's poses
    # from 4-5 POIs were degenerate (height ~0 m, tilt 45-135 deg and yaw up to 180 deg off)
    min_pose_pois: int | None = None
    pose_height_m: tuple[float, float] | None = None
    # POIs chosen per window away from floor-zone edges over the window (the room's zones at the
    # predicted poses): a ``vlp.placement.PlacementConfig`` over ``candidate_layout``; None = off
    placement: object | None = None
    # pairs that see an LED's specular lobe on a glossy floor, predicted from the filter's pose
    # at the window's centre and the room's material map: a ``vlp.specular.SpecularConfig``
    # (reason "specular"); None = off
    specular: object | None = None
    max_prediction_sigma_m: float = 0.5  # run_gated_fusion: no prediction from a filter less sure
    prediction_hold_s: float = 0.0  # run_gated_fusion: ``FilterPredictor.hold_s``
    room_margin_m: float | None = 0.5  # run_gated_fusion: drop fixes this far outside the floor
    # bounds or outside 0 < z < ceiling (``plausible_fix``); None keeps every fix

    def __post_init__(self) -> None:
        if not (self.candidate_layout == "paper3x3" or self.candidate_layout.startswith(("grid:", "spread:"))):
            raise ConfigError(f"candidate_layout must be 'paper3x3', 'grid:<n>' or 'spread:<nu>x<nv>', "
                              f"got {self.candidate_layout!r}")
        if not 0 <= self.detrend_order <= 3:
            raise ConfigError(f"detrend_order must be 0..3, got {self.detrend_order}")
        if self.n_select < 4:
            raise ConfigError(f"n_select must be >= 4 (PnP), got {self.n_select}")
        if not self.prediction_hold_s >= 0:
            raise ConfigError(f"prediction_hold_s must be >= 0, got {self.prediction_hold_s}")

    def to_dict(self) -> dict:
        from dataclasses import asdict

        d = asdict(replace(self, material=None))
        d["material"] = None if self.material is None else asdict(self.material)
        if self.specular is None:
            d.pop("specular")
        if self.placement is None:
            d.pop("placement")
        return d


def tracker_gating(candidate_layout: str = "spread:5x3", n_select: int = 15) -> GatingConfig:
    """The gate for the tracker's VLP (``tools.pipeline.tracker_vlp_config``): every POI of its
    layout tracked and used (``n_select`` = the layout's size, no placement), the body-model
    prediction and material awareness on, and thresholds chosen on shadow-walk seeds 0-1 (calibrated
    paper room) against the simulator's true blocked pairs (a pair blocked at >= 3 of 5 instants
    of its window; ``tools.experiments.shadow_walk.gate_truth_scores``):

    - the body placed at 9 instants of the window (``window_samples``; >= 5 of them with a filter
      pose, ``min_window_samples``), a pair gated when blocked at >= 4 of them
      (``predict_fraction`` 0.4) with a 1 cm margin.  Session 4's 5 instants with >= 3 blocked
      (0.6, no margin) missed the shadow's temporal edges: of seed 0's 420 missed pairs (of 2070
      truly blocked) 295 were predicted at 0-2 of 5 instants while truly blocked at 3 (light loss
      over the window median 0.65: they matter), 111 fell in the 17 windows before the filter's
      first fix (no pose to predict from), 14 were kept by the amplitude check.  Offline on the
      loop's predicted poses, pooled precision / recall: session 4's gate 0.958 / 0.831 (seeds
      0-1) and 0.952 / 0.847 (held-out 2-3); 5 instants at >= 2: 0.916 / 0.911 and 0.892 / 0.925;
      this gate 0.926 / 0.907 and 0.908 / 0.918.  The prediction hardly needs the position: the
      body's shadow moves with the phone, so which POI loses which LED depends on where the LEDs
      are relative to the phone (a few 0.1 m matter little at 1-2 m);
    - a filter std up to 1 m (``max_prediction_sigma_m``) and the position held for 3 s past the
      filter's extrapolation limit (``prediction_hold_s``: the walker stands at each lane's end);
    - a predicted pair is kept only when its amplitude is within 0.1 (log) of its POI's gain at
      an SNR above 20 (``contradict_*``; the paper-grid 0.25 / 8 cost 0.13 of recall for 0.04
      of precision).
    In the loop with replay's filter (`refrec experiment shadow-walk --seeds 4`, session 5's
    tree), seeds 0-3: precision 0.950 / 0.942 / 0.935 / 0.944, recall 0.889 / 0.946 / 0.946 /
    0.936, pooled 0.942 / 0.929 (seeds 0-1 0.946 / 0.918, held-out 2-3 0.939 / 0.941); session 4's
    gate on the same tree 0.973 / 0.861.  The fused track hardly changes (0.223 m against 0.224
    ungated and 0.222 with session 4's gate): the walking window, not the shadow, limits the VLP
    fixes (an oracle gate does not make them better either)."""
    shadow = ShadowConfig(body=BodyModel(margin_m=0.01), predict_fraction=0.4, window_samples=9,
                          min_window_samples=5, contradict_log=0.1, contradict_snr=20.0)
    return GatingConfig(candidate_layout=candidate_layout, n_select=n_select, shadow=shadow,
                        max_prediction_sigma_m=1.0, prediction_hold_s=3.0)


class GatedVlpEstimator(VlpEstimator):
    """``VlpEstimator`` over candidate POIs, gating (POI, LED) pairs per window (module doc)."""

    def __init__(self, room: Room, camera: CameraModel, config: VlpConfig = VlpConfig(),
                 gating: GatingConfig = GatingConfig(), predictor: Predictor | None = None):
        super().__init__(room, camera, replace(config, poi_layout=gating.candidate_layout))
        self.gating = gating
        self.predictor = predictor
        self.led_positions_m = room.led_positions_m
        K = len(self.led_positions_m)
        self._drops = DropTracker(len(self.layout), K, gating.shadow)
        self._shape = float(np.mean(self.model.shape))
        self.last_log: GateLog | None = None
        self.last_floor_steps = None  # vlp.edges.FloorSteps of the last window (floor_edges on)
        self.logs: list[GateLog] = []
        self.placer = None  # vlp.placement.ZonePlacer (GatingConfig.placement)
        if gating.placement is not None:
            from .placement import ZonePlacer

            self.placer = ZonePlacer(room, camera, self.layout, gating.placement)
        self.materials = None
        if gating.materials:
            from .materials import MaterialConfig, MaterialTracker

            self.materials = MaterialTracker(room, camera, self.layout, gating.material or MaterialConfig(),
                                             window_frames=config.window_frames)

    def _intensities(self, frame: np.ndarray) -> np.ndarray:
        x = super()._intensities(frame)
        if self.materials is not None:
            self.materials.push(frame, x)
        return x

    def spectrum(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(amplitudes, amplitude_sigma, phases) (P, K) of the current window.

        With ``detrend_order`` d > 0 the tones are fitted together with a polynomial of degree d
        in time (least squares on the window's timing-corrected instants): walking, a POI's
        floor point slides ~1 m per window, its DC level drifts with the illumination and a
        ramp leaks into the low bins (a ramp's DFT falls as 1/q, so LED 0 at bin 1 suffers most);
        the polynomial absorbs the drift.  Otherwise the base class's sliding DFT."""
        self.last_floor_steps = None
        if self.gating.floor_edges is not None and self.config.timing_correction:
            return self._edge_spectrum(self.gating.floor_edges)
        d = self.gating.detrend_order
        if d == 0 or not self.config.timing_correction:
            return super().spectrum()
        xs, tau = self._sdft.window()
        w = 2.0 * np.pi * np.concatenate([self._freqs, self._noise_freqs])
        tc = tau - tau.mean()
        span = max(float(np.ptp(tc)), 1e-9)
        cols = [(tc / span) ** j for j in range(d + 1)]
        for wk in w:
            cols += [np.cos(wk * tau), np.sin(wk * tau)]
        A = np.column_stack(cols)
        coef, *_ = np.linalg.lstsq(A, xs, rcond=None)
        ab = coef[d + 1:].reshape(len(w), 2, -1)  # (M, [cos, sin], P)
        B = (0.5 * (ab[:, 0] - 1j * ab[:, 1])).T  # x ~ sum 2 Re(B e^{j w t})
        k = len(self._freqs)
        return (amplitudes(B[:, :k], self.correction), amplitude_noise(B[:, k:], self.correction),
                np.angle(B[:, :k]))

    def _edge_spectrum(self, cfg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The spectrum with floor edges found per POI (``vlp.edges.fit_floor_steps``) and, in
        mode "correct", divided out (``vlp.edges.step_corrected_tones``); ``last_floor_steps``
        keeps them (mode "drop" gates those POIs in ``estimate``)."""
        from .edges import fit_floor_steps, step_corrected_tones

        xs, tau = self._sdft.window()
        w = 2.0 * np.pi * np.concatenate([self._freqs, self._noise_freqs])
        steps = fit_floor_steps(xs, tau, w, cfg)
        self.last_floor_steps = steps
        if cfg.mode == "correct":
            B = step_corrected_tones(xs, tau, w, steps, cfg)
        else:
            B = step_corrected_tones(xs, tau, w, replace(steps, edge=np.zeros_like(steps.edge)), cfg)
        k = len(self._freqs)
        return (amplitudes(B[:, :k], self.correction), amplitude_noise(B[:, k:], self.correction),
                np.angle(B[:, :k]))

    def _window_instants(self) -> tuple[int, int]:
        N = self.config.window_frames
        c = self._sdft.count
        return int(self._t[c % N]), int(self._t[(c - 1) % N])

    def _floor_points(self, p, R) -> np.ndarray:
        return floor_points_from_pose(self.camera, p, R, self.pixels_undist_px)[0]

    def estimate(self) -> VlpResult:
        self._ensure_retimed()
        amp, sig, ph = self.spectrum()
        t_first, t_last = self._window_instants()
        centre, arrival = window_times_ns(t_first, t_last, self.camera, self._mean_row)
        g = self.gating
        S = g.shadow
        C, K = amp.shape
        poses = []
        pose_t = []
        if self.predictor is not None:
            for t in np.linspace(t_first, t_last, S.window_samples):
                pr = self.predictor(int(t))
                if pr is not None:
                    poses.append(pr)
                    pose_t.append(int(t))
            if len(poses) < S.min_window_samples:
                poses = []  # the filter covers too little of the window (it just started or lost track)
        frac = None
        predicted = None
        log_pred = None
        specular = None
        if poses:
            inst = blocked_instants(poses, self._floor_points, self.led_positions_m, S.body)
            frac = inst.astype(float).mean(axis=0)
            predicted = frac >= S.predict_fraction
            pc = self.predictor(int(centre))
            if pc is not None:
                F = self._floor_points(*pc)
                if g.specular is not None:
                    specular = self._specular_pairs(F, *pc)
                if self.calibration_free:
                    self._shape = fit_shape_at_points(self.model, amp, sig, F, predicted, self._shape)
                    log_pred = unit_gain_log_model(self.model.with_shape(self._shape), F)
                else:
                    log_pred = unit_gain_log_model(self.model, F)
            predicted = confirm_predicted(predicted, amp, sig, log_pred, S)
        mat_gate = mat_inflate = None
        mat_info = None
        if self.materials is not None:
            p_pred = None if not poses else self._floor_points(*poses[len(poses) // 2])
            mat_info = self.materials.assess(p_pred)
            mat_gate, mat_inflate = mat_info.gate, mat_info.sigma_inflation
        exclude = predicted if (g.predict and predicted is not None) else np.zeros((C, K), bool)
        ratio = ratio_outliers(amp, sig, log_pred, S, exclude, self.config.min_snr) if g.ratio else None
        excl2 = exclude | (ratio if ratio is not None else False)
        drop = None
        if g.drop:
            # a drop counts when the pair also sits below its POI now (the phone turning changes
            # every pair's history; a real shadow also shows in the POI's LED profile)
            dev_now = pair_deviation(amp, sig, log_pred, excl2)
            with np.errstate(invalid="ignore"):
                drop = self._drops.update(amp, sig, excl2) & (dev_now < -S.drop_confirm_log)
        resid = residual_outliers(amp, sig, log_pred, S, excl2) if (g.residual and log_pred is not None) else None
        edge = self.last_floor_steps
        if edge is not None and g.floor_edges.mode == "drop":
            mat_gate = edge.edge if mat_gate is None else (np.asarray(mat_gate, bool) | edge.edge)
        mat_pairs = None if mat_gate is None else np.repeat(np.asarray(mat_gate, bool)[:, None], K, axis=1)
        gated, reason = combine_reasons([("predicted_shadow", predicted if g.predict else None),
                                         ("material", mat_pairs), ("specular", specular), ("ratio", ratio),
                                         ("drop", drop), ("residual", resid)], (C, K))
        if self.placer is not None:
            sel = self.placer.choose(poses, gated, int(centre), (t_first, t_last))
        elif g.place:
            cost = None if frac is None else np.maximum(frac, gated.astype(float))
            if cost is None:
                cost = gated.astype(float)
            sel = place_pois(self.layout.centers_px, cost, g.n_select,
                             exclude_poi=np.sum(~gated, axis=1) < 3)
        else:
            sel = np.arange(min(g.n_select, C))
        if poses and g.shadow_refit and self.config.timing_correction:
            # after the gate's decisions (taken on the base spectrum, so they do not change): the
            # refitted tone of a partly shadowed pair is its unshadowed amplitude
            amp, sig, ph = self._shadow_refit(amp, sig, ph, pose_t, inst)
        a = np.where(gated, 0.0, amp)[sel]
        s = sig[sel] * (1.0 if mat_inflate is None else np.asarray(mat_inflate, float)[sel, None])
        res = self._solve(a, s, sel, ph[sel], centre, arrival, (t_first, t_last))
        if g.robust_pnp is not None:
            from .edges import robust_floor_pose

            res = robust_floor_pose(res, self.camera, self.pixels_undist_px[sel], self.config,
                                    target_rms_px=float(g.robust_pnp[0]), min_pois=int(g.robust_pnp[1]))
        res = window_checked(res, self.config, self.room, self._window_rotation_rad)  # as VlpEstimator.estimate
        if res.accepted and res.p_m is not None and (
                (g.min_pose_pois is not None and int(np.sum(res.poi_valid)) < g.min_pose_pois)
                or (g.pose_height_m is not None and not g.pose_height_m[0] <= float(res.p_m[2]) <= g.pose_height_m[1])):
            res = replace(res, accepted=False)
        if res.shape_fit is not None and np.isfinite(res.shape_fit):
            self._shape = float(res.shape_fit)
        log = GateLog(int(centre), gated[sel], reason[sel], sel, None if frac is None else frac[sel])
        if mat_info is not None:
            self.materials.update_models(res, sel, gated[sel])
        self.last_log = log
        self.logs.append(log)
        return res

    def _specular_pairs(self, F: np.ndarray, p_m: np.ndarray, R_world_from_body: np.ndarray) -> np.ndarray:
        """(C, K) pairs in a specular lobe (``vlp.specular``) at the predicted centre pose, on
        the materials the room's map gives at the predicted floor points ``F``."""
        from .pose import camera_from_body_pose
        from .specular import specular_pairs

        centre_m, _ = camera_from_body_pose(np.asarray(p_m, float), np.asarray(R_world_from_body, float),
                                            self.camera.T_body_from_camera)
        mats = self.room.material_at(np.asarray(F, float)[:, :2])
        return specular_pairs(F, centre_m, self.led_positions_m, mats, self.gating.specular)

    def _shadow_refit(self, amp, sig, ph, pose_t: list[int], inst: np.ndarray):
        """(amp, sig, ph) with the POIs a predicted shadow edge crosses refitted
        (``vlp.shadow.refit_shadow_edges``; the visibility from the J predicted instants ``inst``
        at ``pose_t``, linear in time to the window's frame stamps)."""
        N = self.config.window_frames
        t_frames = oldest_first(self._t, self._sdft.count % N)
        xs, tau = self._sdft.window()
        w = 2.0 * np.pi * np.concatenate([self._freqs, self._noise_freqs])
        k = len(self._freqs)
        B, poi = refit_shadow_edges(xs, tau, w, k, visibility_profiles(np.asarray(pose_t), inst, t_frames))
        if not np.any(poi):
            return amp, sig, ph
        amp, sig, ph = amp.copy(), sig.copy(), ph.copy()
        amp[poi] = amplitudes(B[poi, :k], self.correction)
        sig[poi] = amplitude_noise(B[poi, k:], self.correction)
        ph[poi] = np.angle(B[poi, :k])
        return amp, sig, ph

    def _solve(self, amp: np.ndarray, amp_sigma: np.ndarray, sel: np.ndarray, phases_rad: np.ndarray,
               centre: int, arrival: int, frames_ns: tuple[int, int]) -> VlpResult:
        """The pose of the selected POIs' gated amplitudes (the unaided ``estimate_from_amplitudes``;
        ``vlp.aided.AidedVlpEstimator`` overrides it).  ``frames_ns``: the window's first and
        last frame stamps."""
        return estimate_from_amplitudes(amp, amp_sigma, self.pixels_undist_px[sel], self.room, self.camera,
                                        self.config, model=self.model, calibration_free=self.calibration_free,
                                        t_ns=centre, arrival_t_ns=arrival, phases_rad=phases_rad, undistorted=True,
                                        grid=self._grid, up_in_body=self._up_in_body, up_sigma_rad=self._up_sigma_rad)


def fit_shape_at_points(model, amp: np.ndarray, amp_sigma: np.ndarray, p_floor_m: np.ndarray,
                        exclude: np.ndarray | None, shape0: float) -> float:
    """The calibration-free spread (eq. 8: equal C', one sigma or m) that best explains the
    window's amplitudes at the *predicted* floor points, each POI with its own gain (closed
    form): a scan over shape0 x [1/2, 2] (the gate's model; the pose fit refits it anyway)."""
    a = np.asarray(amp, float)
    s = np.maximum(np.asarray(amp_sigma, float), 1e-12)
    ok = np.isfinite(a) & (a > 2.0 * s)
    if exclude is not None:
        ok &= ~np.asarray(exclude, bool)
    w2 = np.where(ok, (a / s) ** 2, 0.0)
    y = np.log(np.maximum(a, 1e-12))
    best, best_cost = shape0, np.inf
    for shape in shape0 * np.geomspace(0.5, 2.0, 13):
        e = np.where(ok, y - unit_gain_log_model(model.with_shape(shape), p_floor_m), 0.0)
        sw = np.maximum(w2.sum(axis=1, keepdims=True), 1e-300)
        cost = float(np.sum(w2 * (e - (w2 * e).sum(axis=1, keepdims=True) / sw) ** 2))
        if cost < best_cost:
            best, best_cost = float(shape), cost
    return best


# -------------------------------------------------------------------------------------------
# VLP and the PDR-propagated filter in one loop


class GatedFusionError(RefrecError):
    """The recording cannot be run through the gated loop (no camera, no IMU, no fix)."""


@dataclass(frozen=True)
class GatedRun:
    fused: Trajectory
    vlp: Trajectory
    logs: list[GateLog]
    results: list[VlpResult]
    n_fixes: int
    candidate_layout: str = "grid:3"
    fixes: list = field(default_factory=list)  # the plausible VLP fixes given to the filter
    filter_result: object | None = None  # fusion.pdr_filter.PdrFusedResult (fix logs, step states)


class FilterPredictor:
    """The gate's ``Predictor`` from a ``fusion.pdr_filter.PdrFilter`` (set ``filter`` once it
    starts): ``(p_m, R_world_from_body)`` at a past instant, or None before the filter starts,
    while its horizontal position std sqrt(trace P_xy) exceeds ``max_sigma_m`` or when the
    position leaves the floor bounds (a wrong pose would gate the wrong pairs).

    ``hold_s``: beyond the filter's extrapolation limit (no step for ``max_extrapolation_s``,
    e.g. the walker turning on the spot at a lane's end) the position of the last predictable
    instant is held for up to ``hold_s`` more, with the attitude turned by the AHRS since then
    (``R(t) = R(t_c) R_ahrs(t_c)^T R_ahrs(t)``, the filter's heading offset fixed); 0 = off.
    On shadow-walk seed 0 (tracker receiver, ``max_sigma_m`` 1) fewer than 3 of a window's 5
    instants had a pose in 157 of 562 windows (at the lane ends, where the walker stands),
    holding 220 of the 2070 truly blocked pairs; with a 3-s hold 121 windows and 199 pairs."""

    def __init__(self, max_sigma_m: float = 0.5, bounds_m: np.ndarray | None = None, hold_s: float = 0.0) -> None:
        self.filter = None
        self.max_sigma_m = float(max_sigma_m)
        self.bounds_m = None if bounds_m is None else np.asarray(bounds_m, float)
        self.hold_s = float(hold_s)

    def _held_pose(self, t_ns: int):
        f = self.filter
        t_last = getattr(f, "t_last_step_ns", None)
        extra = getattr(f, "max_extrapolation_s", None)
        if self.hold_s <= 0 or t_last is None or extra is None or not hasattr(f, "ahrs_at"):
            return None
        t_c = int(t_last + extra * 1e9)
        if not t_c < t_ns <= t_c + self.hold_s * 1e9:
            return None
        pose = f.pose_at(t_c)
        if pose is None:
            return None
        R = pose.R_world_from_body @ np.asarray(f.ahrs_at(t_c)).T @ np.asarray(f.ahrs_at(int(t_ns)))
        return replace(pose, R_world_from_body=R)

    def __call__(self, t_ns: int):
        if self.filter is None:
            return None
        pose = self.filter.pose_at(int(t_ns))
        if pose is None:
            pose = self._held_pose(int(t_ns))
        if pose is None or not np.all(np.isfinite(pose.p_m)):
            return None
        if np.sqrt(max(float(np.trace(pose.cov_xy)), 0.0)) > self.max_sigma_m:
            return None
        if self.bounds_m is not None and not (np.all(pose.p_m[:2] >= self.bounds_m[0])
                                              and np.all(pose.p_m[:2] <= self.bounds_m[1])):
            return None
        return pose.p_m, pose.R_world_from_body


def plausible_fix(fix, room: Room, margin_m: float) -> bool:
    """A VLP fix the room allows: horizontal position within ``margin_m`` of the floor bounds,
    0 < z < ceiling, finite covariance.  (A fix hundreds of metres away is a failed PnP, and one
    such fix forced into the filter after its rejections can make it diverge.)"""
    return within_room(fix.p_m, room, margin_m) and bool(np.all(np.isfinite(fix.cov)))


def run_gated_fusion(recording: Recording, room: Room | None = None, vlp_config: VlpConfig = VlpConfig(),
                     filter_config=None, gating_config: GatingConfig = GatingConfig(), *,
                     pdr_config=None, progress: bool = False, aided=None,
                     poi_means: np.ndarray | None = None, name: str = "fused_gated") -> GatedRun:
    """VLP with gating and the PDR-propagated filter (``fusion.pdr_filter.PdrFilter``) in one
    loop (module docstring); returns a ``GatedRun`` (fused Trajectory at the IMU rate from the
    first fix, VLP Trajectory, gate logs, results).

    Per frame: the filter is fed the PDR steps up to the frame's arrival (end of readout), the
    frame is pushed, and a new fix is applied at its own time (the window centre, by the
    filter's rollback).  The filter starts at the first plausible fix (``plausible_fix``):
    ``pdr.tracker.run_pdr`` is started at that fix (``fusion.pdr_filter.start_pdr``), as
    ``fusion.pdr_filter.run_pdr_fused`` does, so with every gate off the loop's fused track is
    ``run_pdr_fused`` on the same fixes.  Without any fix the filter can start from, the fused
    trajectory is empty (``n_fixes`` 0, ``filter_result`` None).

    ``aided`` (a ``vlp.aided.AidedConfig``): the windows are solved by the tracker-aided,
    motion-aware fit once the filter runs (``vlp.aided.AidedVlpEstimator``; the gate's switches
    still apply).  ``poi_means`` (T, P): the frames' POI means for ``gating_config``'s
    candidate layout (e.g. logged), pushed instead of decoding the frames (no material
    awareness then).  ``name``: the fused trajectory's name.

    With ``vlp_config.gravity_sigma_rad`` set (the joint receiver of
    ``tools.vlp_presets.tracker_vlp_config()``) every window is told the AHRS's gravity direction
    at its centre and the turn over it (``VlpEstimator.set_gravity``), as in ``refrec replay``:
    the joint fit gets the tilt prior and the window-rotation limit applies.  Gated pairs enter
    the joint fit with zero amplitude, i.e. below ``min_snr``: they carry no weight there either."""
    from fusion.pdr_filter import PdrFilter, PdrFilterConfig, first_consistent_fix, start_pdr
    from fusion.pdr_stops import filter_steps

    filter_config = filter_config or PdrFilterConfig()
    room = room if room is not None else recording.room
    if room is None or recording.camera is None or recording.frames is None or recording.imu is None:
        raise GatedFusionError("run_gated_fusion needs a recording with cam0, imu0 and room.yaml")
    imu = recording.imu
    if len(imu.t_ns) < 2:
        raise GatedFusionError("run_gated_fusion needs at least two IMU samples")
    # the AHRS (run_pdr's attitude, yaw started at 0): the first fix's tilt check and the joint
    # fit's gravity feed (below)
    gravity = vlp_config.gravity_sigma_rad is not None and len(recording.frames)
    ahrs = None
    if filter_config.max_tilt_error_rad is not None or gravity:
        from pdr.tracker import ahrs_attitude

        ahrs = ahrs_attitude(imu, pdr_config)
    if poi_means is not None and gating_config.materials:
        raise ConfigError("run_gated_fusion: material awareness needs the frames, not poi_means")
    if aided is not None:
        from .aided import AidedVlpEstimator, FilterAid

        predictor = FilterAid(aided.max_prediction_sigma_m, room.floor_bounds_m, aided.z_sigma_m)
        est = AidedVlpEstimator(room, recording.camera, vlp_config, gating_config, predictor, aided)
    else:
        predictor = FilterPredictor(gating_config.max_prediction_sigma_m, room.floor_bounds_m,
                                    gating_config.prediction_hold_s)
        est = GatedVlpEstimator(room, recording.camera, vlp_config, gating_config, predictor=predictor)
    up = turned = None
    if gravity:
        # the AHRS's gravity at each window's centre and the turn over it, as the replay feeds
        # its estimator (``tools.pipeline.run_camera_vlp``)
        from .estimator import tilt_instants_ns, window_tilt_inputs

        instants = tilt_instants_ns(recording.frames.t_ns, vlp_config.window_frames, recording.camera.rate_hz)
        up, turned = window_tilt_inputs(*(ahrs.at_sample(t) for t in instants))
    cam = recording.camera
    exp_ns = int(round((cam.exposure_s or 0.0) * 1e9))
    read_ns = int(round(cam.height * cam.line_time_s * 1e9))
    filt = None
    steps: list = []
    si = 0
    results: list[VlpResult] = []
    fixes: list = []

    frames = range(len(recording.frames))
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc="gated vlp+pdr filter", unit="frame")
    for i in frames:
        t_frame = int(recording.frames.t_ns[i])
        arrival = t_frame + exp_ns + read_ns
        while filt is not None and si < len(steps) and steps[si].t_ns <= arrival:
            filt.predict(steps[si])
            si += 1
        if up is not None:
            est.set_gravity(up[i], vlp_config.gravity_sigma_rad, float(turned[i]))
        r = (est.push(t_frame, recording.frames.load(i)) if poi_means is None
             else est.push_intensities(t_frame, poi_means[i]))
        if r is None:
            continue
        results.append(r)
        m = r.measurement
        if m is None or (gating_config.room_margin_m is not None
                         and not plausible_fix(m, room, gating_config.room_margin_m)):
            continue
        if filt is None and filter_config.max_tilt_error_rad is not None and first_consistent_fix(
                imu, [m, m], filter_config.max_tilt_error_rad, pdr_config, ahrs) != 0:
            continue  # the filter starts at a fix whose tilt agrees with the AHRS
        fixes.append(m)
        if filt is None:
            pdr = start_pdr(imu, m, pdr_config)
            filt = PdrFilter(m, pdr.attitude, filter_config)
            predictor.filter = filt
            steps = filter_steps(pdr.log, imu, int(m.t_ns), filter_config)  # as run_pdr_fused (stop model)
            while si < len(steps) and steps[si].t_ns <= arrival:
                filt.predict(steps[si])
                si += 1
        else:
            filt.update(m)
    if filt is None:  # no fix the filter could start from: an empty fused trajectory
        fused = Trajectory(name, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 4)))
        return GatedRun(fused, trajectory_from_results(results, "vlp_gated"), est.logs, results, 0,
                        gating_config.candidate_layout, fixes, None)
    for step in steps[si:]:
        filt.predict(step)
    res = filt.result(imu.t_ns)
    tr = res.trajectory
    fused = Trajectory(name, tr.t_ns, tr.p_m, tr.q_wxyz, tr.cov_p)
    return GatedRun(fused, trajectory_from_results(results, "vlp_gated"), est.logs, results, len(fixes),
                    gating_config.candidate_layout, fixes, res)
