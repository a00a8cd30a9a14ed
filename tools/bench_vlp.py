"""`refrec bench` VLP part: latency from a new frame to a 6DoF estimate.

Nine 32 x 32 POIs, four LEDs, the paper's two-stage method, frames of a static pose rendered by
``vlp.synthetic`` (generalised-Lambertian LEDs; the estimator uses that model with the room's
nominal power / order, so the estimate is a real, accepted one).  Everything is measured in one
run on one core (``refrec bench`` pins the process; ``cpu_affinity`` says how many cores this
process may use), median and p95 over the frames once the window is full:
- ``latency_*``: ``VlpEstimator.push`` (POI means, frame-timing offset, sliding timed DFT,
  amplitudes, floor points, PnP, refinement, covariance) per frame: our default pipeline.
- ``latency_compiled``: whether the floor-point and PnP-refinement kernels run compiled by numba
  (optional; ``vlp.pose._jit_refine``, ``vlp.floorpoint._jit_warm``, both cached on disk and loaded
  during the untimed first window); ``latency_numpy_*``: the same pipeline on the numpy path (the
  kernels off, as without numba), ``numpy_last_fix_dp_m`` its last fix against ours (rounding).
- ``latency_pnp_warm_start_*``: the same with ``VlpEstimator(pnp_warm_start=True)`` (the PnP
  refinement starts at the previous window's pose, SQPNP only when that does not converge; not
  the default: its fixes differ from a fresh solve by a fraction of sigma, ``vlp.pose``);
  ``pnp_warm_start_last_fix_dp_m`` is that difference on the last frame.
- ``latency_envelope_*``: the same with ``timing_model="envelope"`` (every frame of the window
  re-timed at each solve: the tracker's set-up for a walking phone, ``vlp.spectrum``).
- ``tracker_solve_*``: one solve of the replay's own set-up (``tools.pipeline.tracker_vlp_config``:
  15 spread POIs, the joint fit with the gravity prior, re-timed windows), the CPU time of a
  push that closes a window (every 5th frame); the per-frame figures above are the paper's
  receiver, as issue 3's target names it.
- ``latency_no_timing_correction_*``: the same with ``timing_correction=False`` (eq. 3 by the
  sliding DFT alone).
- ``naive_latency_*``: the same stages (same warm starts) but the window's spectrum recomputed
  each frame by ``numpy.fft.rfft`` over all N frames (the paper's Section 5.3), no timing
  correction.  ``latency_ratio_ours_over_naive`` = ours / naive (below 1: ours is faster);
  ``latency_ratio_naive_over_sliding`` = naive / no-timing-correction (the sliding DFT's gain).
- ``naive_timed_latency_*``: our algorithm done naively: the new frame's timing offset as ours,
  then the timed fit (``vlp.spectrum.timed_dft``, least squares) of the whole window recomputed
  each frame; ``latency_ratio_ours_over_naive_timed`` = ours / that.
- ``stage_<name>_median_ms``: our pipeline's per-frame CPU time in each stage (a separate pass
  with a clock around each stage function; ``stage_other`` is the rest of ``push``: the
  estimator's own bookkeeping, result records).  ``poi_means`` clocks
  ``VlpEstimator._intensities`` (since session 8 the 3 x 3 gather no longer calls
  ``vlp.intensity.poi_means``), ``amplitudes`` includes the phases (``window_amplitudes``).
  ``pnp_refine`` is the part of ``pnp`` spent in
  the weighted Gauss-Newton refinement and covariance (the compiled kernel when numba is there), ``pnp_init`` the part spent in
  ``cv2.solvePnPGeneric`` (SQPNP), the rest of ``pnp`` being the start check.
- ``spectrum_*``: the spectrum stage alone on random POI means, sliding DFT vs per-frame FFT
  and their ratio; ``spectrum_timed_sliding_*``: the timing-corrected sliding fit (push +
  solve), ``spectrum_timed_with_offset_*`` that plus the per-frame timing offset, i.e. the whole
  spectrum stage of our pipeline.

Latencies are the thread's CPU time (``time.thread_time``), so other processes sharing the core
do not inflate them; ``latency_wall_median_ms`` is the wall-clock figure of the same calls.
"""
from __future__ import annotations

import os
import time
from contextlib import contextmanager
from dataclasses import replace

import numpy as np


def _median_ms(v) -> float:
    return float(np.median(v) * 1e3)


def _p95_ms(v) -> float:
    return float(np.percentile(v, 95) * 1e3)


def _timed(fn, stage: str, acc: dict):
    def wrapper(*args, **kwargs):
        t0 = time.thread_time()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[stage] = acc.get(stage, 0.0) + time.thread_time() - t0
    return wrapper


@contextmanager
def _stage_clock(targets):
    """Wrap ``(owner, attribute, stage)`` callables with a CPU clock for the duration; yields
    the per-stage accumulator (seconds).  Targets whose attribute does not exist are skipped."""
    acc: dict[str, float] = {}
    saved = []
    try:
        for owner, attr, stage in targets:
            fn = getattr(owner, attr, None)
            if fn is None:
                continue
            saved.append((owner, attr, fn))
            setattr(owner, attr, _timed(fn, stage, acc))
        yield acc
    finally:
        for owner, attr, fn in reversed(saved):
            setattr(owner, attr, fn)


# top-level stages of VlpEstimator.push (sum + "other" = push); "pnp_refine", "pnp_init" are inside "pnp"
_TOP_STAGES = ("poi_means", "timing_offset", "sliding_update", "spectrum_solve", "amplitudes",
               "floor_points", "pnp")
_SUB_STAGES = ("pnp_refine", "pnp_init")


def _stage_targets():
    import cv2

    import vlp.estimator as E
    import vlp.pose as P
    from vlp.spectrum import SlidingTimedDft

    return [(E.VlpEstimator, "_intensities", "poi_means"), (E, "_timing_offset_one", "timing_offset"),
            (SlidingTimedDft, "push", "sliding_update"), (SlidingTimedDft, "mean", "sliding_update"),
            (SlidingTimedDft, "spectrum_view", "spectrum_solve"),
            (E, "amplitudes", "amplitudes"), (E, "amplitude_noise", "amplitudes"),
            (E, "window_amplitudes", "amplitudes"),
            (E, "solve_floor_points", "floor_points"), (E, "fit_calibration_free", "floor_points"),
            (E, "solve_pnp", "pnp"), (P, "_refine", "pnp_refine"), (P, "_refine_cam", "pnp_refine"),
            (cv2, "solvePnPGeneric", "pnp_init")]


@contextmanager
def _kernel_clock(acc: dict):
    """Clock the compiled PnP refinement (``vlp.pose._jit_refine``'s kernel) as "pnp_refine"."""
    import vlp.pose as P

    build = P._jit_refine
    kernel = build()
    if kernel is None:
        yield
        return
    timed = _timed(kernel, "pnp_refine", acc)
    P._jit_refine = lambda: timed
    try:
        yield
    finally:
        P._jit_refine = build


@contextmanager
def _numpy_path():
    """The numpy path of ``vlp.pose`` and ``vlp.floorpoint`` (their numba kernels off) for the
    duration: the pipeline as without numba, for ``latency_numpy_*``."""
    import vlp.floorpoint as F
    import vlp.pose as P

    saved = P._jit_refine, F._jit_warm
    P._jit_refine, F._jit_warm = (lambda: None), (lambda: None)
    try:
        yield
    finally:
        P._jit_refine, F._jit_warm = saved


def bench(n_frames: int = 400, seed: int = 0) -> dict:
    from vlp.config import VlpConfig
    from vlp.estimator import VlpEstimator, estimate_from_amplitudes
    from vlp.spectrum import amplitude_noise, amplitudes, timed_dft, timing_offset
    from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg, render_frames

    rng = np.random.default_rng(seed)
    room = paper_room()
    camera = paper_camera((640, 360))
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0)
    t_ns, frames = render_frames(room, camera, p, R, 50, rng, noise_std=1.0)  # 1 s: periodic
    config = VlpConfig(ranging="nominal", model="lambertian", poi_size_px=32)
    N = config.window_frames

    def stamp(i: int) -> int:
        return int(t_ns[0] + i * 20_000_000)

    # ours: the default pipeline (timing correction on)
    est = VlpEstimator(room, camera, config)
    lat, wall = [], []
    for i in range(n_frames):
        fr = frames[i % len(frames)]
        w0, t0 = time.perf_counter(), time.thread_time()
        res = est.push(stamp(i), fr)
        t1, w1 = time.thread_time(), time.perf_counter()
        if i >= N:
            lat.append(t1 - t0)
            wall.append(w1 - w0)
    ok = res is not None and res.accepted
    from vlp.floorpoint import _jit_warm
    from vlp.pose import _jit_refine

    compiled = _jit_refine() is not None and _jit_warm() is not None

    # the same with the PnP refinement started at the previous window's pose (SQPNP skipped
    # when that converges: VlpEstimator(pnp_warm_start=True), a static receiver's option)
    def pushes(estimator):
        """CPU time of each push once the window is full, and the last result."""
        out, last = [], None
        for i in range(n_frames):
            t0 = time.thread_time()
            last = estimator.push(stamp(i), frames[i % len(frames)])
            if i >= N:
                out.append(time.thread_time() - t0)
        return out, last

    lat_warm, res_warm = pushes(VlpEstimator(room, camera, config, pnp_warm_start=True))
    ok_warm = res_warm is not None and res_warm.accepted
    warm_dp = float(np.max(np.abs(res_warm.p_m - res.p_m))) if ok_warm and ok else float("nan")

    # the same on the numpy path (the numba kernels of the floor points and PnP refinement off)
    with _numpy_path():
        lat_numpy, res_numpy = pushes(VlpEstimator(room, camera, config))
    numpy_dp = float(np.max(np.abs(res_numpy.p_m - res.p_m))) if ok and res_numpy.accepted else float("nan")

    # the same without the frame-timing correction: the paper's eq. (3) by the sliding DFT alone
    lat_plain, _ = pushes(VlpEstimator(room, camera, replace(config, timing_correction=False)))

    # the same with the window re-timed at each solve (timing_model="envelope", the tracker's
    # set-up for walking phones: tools.pipeline.tracker_vlp_config)
    lat_env, res_env = pushes(VlpEstimator(room, camera, replace(config, timing_model="envelope")))
    ok_env = res_env is not None and res_env.accepted

    # the replay's tracker set-up (tools.pipeline.tracker_vlp_config: 15 spread POIs, the joint
    # fit with the gravity prior, a solve every 5th frame): CPU time of each solve (push of a
    # frame that closes a window), the true up in the body frame as the AHRS would give it
    from tools.pipeline import tracker_vlp_config

    tcfg = replace(tracker_vlp_config(), ranging="nominal")
    est_t = VlpEstimator(room, camera, tcfg)
    solve_t, n_ok = [], 0
    for i in range(n_frames):
        est_t.set_gravity(R[2], tcfg.gravity_sigma_rad, 0.0)
        t0 = time.thread_time()
        r = est_t.push(stamp(i), frames[i % len(frames)])
        if r is not None:
            solve_t.append(time.thread_time() - t0)
            n_ok += bool(r.accepted)

    # naive: FFT of the whole window every frame, then the same estimation stages (and the same
    # POI means as ours: ``VlpEstimator._intensities``, linearised through the tone curve)
    ring = np.zeros((N, len(est.layout)))
    k = len(est.led_bins)
    bins = np.concatenate([est.led_bins, est.noise_bins]).astype(int)
    naive, lat_fft = [], []
    prev_xy = None

    def naive_solve(B, xy_init):
        """The estimation stages after the spectrum, as ours (amplitudes, floor points started
        at the last window's, PnP); returns the next window's floor-point start."""
        amp, sig = amplitudes(B[:, :k], est.correction), amplitude_noise(B[:, k:], est.correction)
        r = estimate_from_amplitudes(amp, sig, est.pixels_undist_px, room, camera, config, model=est.model,
                                     calibration_free=False, undistorted=True, grid=est._grid,
                                     xy_init=xy_init if config.floor_warm_start else None)
        return r.floor.xy_m if np.all(r.floor.valid) else None
    for i in range(n_frames):
        fr = frames[i % len(frames)]
        t0 = time.thread_time()
        ring = np.roll(ring, -1, axis=0)
        ring[-1] = est._intensities(fr)
        if i >= N:
            ts = time.thread_time()
            B = np.fft.rfft(ring, axis=0).T[:, bins] / N
            lat_fft.append(time.thread_time() - ts)
            prev_xy = naive_solve(B, prev_xy)
            naive.append(time.thread_time() - t0)

    # naive with our timing correction: each frame's offset against the previous window's fit
    # (as ours), then the timed fit of the whole window recomputed (least squares over N frames)
    f_led = room.led_frequencies_hz
    f_all = np.concatenate([f_led, est.noise_bins * camera.rate_hz / N])
    ring = np.zeros((N, len(est.layout)))
    tau_ring = np.zeros(N)
    naive_timed = []
    prev_xy, B = None, None
    for i in range(n_frames):
        fr = frames[i % len(frames)]
        t0 = time.thread_time()
        xi = est._intensities(fr)
        tau = (stamp(i) - stamp(0)) * 1e-9
        if B is not None:
            d = float(timing_offset(xi[None], np.array([tau]), B[:, :k], f_led, ring.mean(axis=0))[0])
            tau += min(max(d, -config.max_timing_offset_s), config.max_timing_offset_s)
        ring = np.roll(ring, -1, axis=0)
        tau_ring = np.roll(tau_ring, -1)
        ring[-1], tau_ring[-1] = xi, tau
        if i >= N - 1:
            B = timed_dft(ring, tau_ring, f_all)
        if i >= N:
            prev_xy = naive_solve(B, prev_xy)
            naive_timed.append(time.thread_time() - t0)

    # per-stage CPU time of our pipeline (separate pass: the clocks cost a little)
    est_staged = VlpEstimator(room, camera, config)
    per_stage: dict[str, list[float]] = {s: [] for s in _TOP_STAGES + _SUB_STAGES + ("other",)}
    with _stage_clock(_stage_targets()) as acc, _kernel_clock(acc):
        for i in range(n_frames):
            acc.clear()
            t0 = time.thread_time()
            res_staged = est_staged.push(stamp(i), frames[i % len(frames)])
            total = time.thread_time() - t0
            if i >= N:
                for s in _TOP_STAGES + _SUB_STAGES:
                    per_stage[s].append(acc.get(s, 0.0))
                per_stage["other"].append(total - sum(acc.get(s, 0.0) for s in _TOP_STAGES))
    staged_identical = bool(res_staged is not None and res is not None and res.p_m is not None
                            and np.array_equal(res_staged.p_m, res.p_m))

    # spectrum stage alone: sliding update vs FFT of the window
    from vlp.spectrum import SlidingDft, SlidingTimedDft

    n_poi = len(est.layout)
    sd = SlidingDft(N, bins.astype(float), n_poi)
    x = rng.standard_normal((n_frames, n_poi))
    slide = []
    for i in range(n_frames):
        t0 = time.thread_time()
        sd.push(x[i])
        if sd.full:
            sd.spectrum()
        if i >= N:
            slide.append(time.thread_time() - t0)
    timed, timed_offset = [], []
    for with_offset, out in ((False, timed), (True, timed_offset)):
        st = SlidingTimedDft(N, f_all, n_poi)
        for i in range(n_frames):
            t0 = time.thread_time()
            tau = i / 50.0
            if with_offset and st.full:
                tau += float(timing_offset(x[i][None], np.array([tau]), st.spectrum()[:, :k], f_led, st.mean())[0])
            st.push(x[i], tau)
            if st.full:
                st.spectrum()
            if i >= N:
                out.append(time.thread_time() - t0)

    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = os.cpu_count() or 0
    out = {
        "latency_median_ms": _median_ms(lat),
        "latency_p95_ms": _p95_ms(lat),
        "latency_p90_ms": float(np.percentile(lat, 90) * 1e3),
        "latency_wall_median_ms": _median_ms(wall),
        "latency_compiled": bool(compiled),
        "latency_numpy_median_ms": _median_ms(lat_numpy),
        "latency_numpy_p95_ms": _p95_ms(lat_numpy),
        "numpy_last_fix_dp_m": numpy_dp,
        "latency_pnp_warm_start_median_ms": _median_ms(lat_warm),
        "latency_pnp_warm_start_p95_ms": _p95_ms(lat_warm),
        "pnp_warm_start_last_fix_dp_m": warm_dp,
        "latency_envelope_median_ms": _median_ms(lat_env),
        "latency_envelope_p95_ms": _p95_ms(lat_env),
        "envelope_accepted": bool(ok_env),
        "latency_no_timing_correction_median_ms": _median_ms(lat_plain),
        "latency_no_timing_correction_p95_ms": _p95_ms(lat_plain),
        "tracker_solve_median_ms": _median_ms(solve_t),
        "tracker_solve_p95_ms": _p95_ms(solve_t),
        "tracker_solves": len(solve_t),
        "tracker_accepted_fraction": n_ok / max(1, len(solve_t)),
        "tracker_method": tcfg.method,
        "naive_latency_median_ms": _median_ms(naive),
        "naive_latency_p95_ms": _p95_ms(naive),
        "latency_ratio_ours_over_naive": _median_ms(lat) / _median_ms(naive),
        "latency_ratio_naive_over_sliding": _median_ms(naive) / _median_ms(lat_plain),
        "naive_timed_latency_median_ms": _median_ms(naive_timed),
        "naive_timed_latency_p95_ms": _p95_ms(naive_timed),
        "latency_ratio_ours_over_naive_timed": _median_ms(lat) / _median_ms(naive_timed),
    }
    for s in _TOP_STAGES + _SUB_STAGES + ("other",):
        out[f"stage_{s}_median_ms"] = _median_ms(per_stage[s])
    out.update({
        "stages_pass_identical_estimate": staged_identical,
        "spectrum_sliding_median_ms": _median_ms(slide),
        "spectrum_fft_median_ms": _median_ms(lat_fft),
        "spectrum_ratio_fft_over_sliding": _median_ms(lat_fft) / _median_ms(slide),
        "spectrum_timed_sliding_median_ms": _median_ms(timed),
        "spectrum_timed_with_offset_median_ms": _median_ms(timed_offset),
        "spectrum_timed_with_offset_p95_ms": _p95_ms(timed_offset),
        "frames_timed": len(lat),
        "pois": n_poi, "poi_size_px": config.poi_size_px, "leds": k, "window_frames": N,
        "cpu_affinity": affinity,
        "estimate_accepted": bool(ok),
        "target_ms": 1.0,
    })
    return out


if __name__ == "__main__":
    for key, value in bench().items():
        print(f"{key}: {value}")
