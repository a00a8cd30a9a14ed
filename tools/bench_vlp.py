"""`refrec bench` VLP part: latency from a new frame to a 6DoF estimate.

Nine 32 x 32 POIs, four LEDs, the paper's two-stage method, frames of a static pose rendered by
``vlp.synthetic`` (generalised-Lambertian LEDs; the estimator uses that model with the room's
nominal power / order, so the estimate is a real, accepted one).  Measured in one run on one core (``refrec bench``
pins the process):
- ``latency_median_ms``: ``VlpEstimator.push`` (POI means, sliding DFT update, amplitudes,
  floor points, PnP, refinement, covariance) per frame once the window is full.
- ``latency_no_timing_correction_median_ms``: the same with ``timing_correction=False`` (eq. 3
  by the sliding DFT alone); ``naive_latency_median_ms``: those stages (same warm starts) but
  the window's spectrum recomputed each frame by ``numpy.fft.rfft`` over all N frames (the
  paper's Section 5.3); ``latency_ratio_naive_over_sliding`` compares these two.
- ``spectrum_*``: the spectrum stage alone, sliding DFT vs per-frame FFT, and their ratio;
  ``spectrum_timed_sliding_median_ms``: the timing-corrected sliding fit the estimator uses by
  default (``VlpConfig.timing_correction``), push + solve.

Latencies are the thread's CPU time (``time.thread_time``), so other processes sharing the core
do not inflate them; ``latency_wall_median_ms`` is the wall-clock figure of the same calls.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np


def bench(n_frames: int = 400, seed: int = 0) -> dict:
    from vlp.config import VlpConfig
    from vlp.estimator import VlpEstimator, estimate_from_amplitudes
    from vlp.intensity import poi_means
    from vlp.spectrum import amplitude_noise, amplitudes
    from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg, render_frames

    rng = np.random.default_rng(seed)
    room = paper_room()
    camera = paper_camera((640, 360))
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0)
    t_ns, frames = render_frames(room, camera, p, R, 50, rng, noise_std=1.0)  # 1 s: periodic
    config = VlpConfig(ranging="nominal", model="lambertian", poi_size_px=32)
    N = config.window_frames

    est = VlpEstimator(room, camera, config)
    lat, wall, lat_spec = [], [], []
    for i in range(n_frames):
        fr = frames[i % len(frames)]
        t = int(t_ns[0] + i * 20_000_000)
        w0, t0 = time.perf_counter(), time.thread_time()
        res = est.push(t, fr)
        t1, w1 = time.thread_time(), time.perf_counter()
        if i >= N:
            lat.append(t1 - t0)
            wall.append(w1 - w0)
    ok = res is not None and res.accepted

    # the same without the frame-timing correction: the paper's eq. (3) by the sliding DFT alone
    est_plain = VlpEstimator(room, camera, replace(config, timing_correction=False))
    lat_plain = []
    for i in range(n_frames):
        fr = frames[i % len(frames)]
        t0 = time.thread_time()
        est_plain.push(int(t_ns[0] + i * 20_000_000), fr)
        if i >= N:
            lat_plain.append(time.thread_time() - t0)

    # naive: FFT of the whole window every frame, then the same estimation stages
    lut = None
    ring = np.zeros((N, 9))
    k = len(est.led_bins)
    bins = np.concatenate([est.led_bins, est.noise_bins]).astype(int)
    naive = []
    prev_xy = None
    for i in range(n_frames):
        fr = frames[i % len(frames)]
        t0 = time.thread_time()
        ring = np.roll(ring, -1, axis=0)
        ring[-1] = poi_means(fr, est.layout, lut)
        if i >= N:
            ts = time.thread_time()
            B = np.fft.rfft(ring, axis=0).T[:, bins] / N
            lat_spec.append(time.thread_time() - ts)
            amp, sig = amplitudes(B[:, :k], est.correction), amplitude_noise(B[:, k:], est.correction)
            r = estimate_from_amplitudes(amp, sig, est.pixels_undist_px, room, camera, config, model=est.model,
                                         calibration_free=False, undistorted=True, grid=est._grid,
                                         xy_init=prev_xy)
            prev_xy = r.floor.xy_m if np.all(r.floor.valid) else None
            naive.append(time.thread_time() - t0)

    # spectrum stage alone: sliding update vs FFT of the window
    from vlp.spectrum import SlidingDft
    sd = SlidingDft(N, bins.astype(float), 9)
    x = rng.standard_normal((n_frames, 9))
    slide = []
    for i in range(n_frames):
        t0 = time.thread_time()
        sd.push(x[i])
        if sd.full:
            sd.spectrum()
        if i >= N:
            slide.append(time.thread_time() - t0)
    from vlp.spectrum import SlidingTimedDft
    st = SlidingTimedDft(N, np.concatenate([room.led_frequencies_hz, est.noise_bins]), 9)
    timed = []
    for i in range(n_frames):
        t0 = time.thread_time()
        st.push(x[i], i / 50.0)
        if st.full:
            st.spectrum()
        if i >= N:
            timed.append(time.thread_time() - t0)
    med = lambda v: float(np.median(v) * 1e3)  # noqa: E731
    return {
        "latency_median_ms": med(lat),
        "latency_p90_ms": float(np.percentile(lat, 90) * 1e3),
        "latency_wall_median_ms": med(wall),
        "naive_latency_median_ms": med(naive),
        "latency_no_timing_correction_median_ms": med(lat_plain),
        "latency_ratio_naive_over_sliding": med(naive) / med(lat_plain),
        "spectrum_sliding_median_ms": med(slide),
        "spectrum_fft_median_ms": med(lat_spec),
        "spectrum_ratio_fft_over_sliding": med(lat_spec) / med(slide),
        "spectrum_timed_sliding_median_ms": med(timed),
        "pois": 9, "poi_size_px": 32, "leds": 4, "window_frames": N,
        "estimate_accepted": bool(ok),
        "target_ms": 1.0,
    }


if __name__ == "__main__":
    for key, value in bench().items():
        print(f"{key}: {value}")
