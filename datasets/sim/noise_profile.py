"""Ranging spread implied by the simulator's noise (docs/simulator.md, "Noise profile").

For the paper-ranging geometry (LED 0 alone, phone flat 1.15 m above a floor point at
horizontal distance d0 from the LED's foot), render static frames, take the mean of a POI of
n x n pixels at the image centre per frame, the DFT over 50 frames (eq. 3) and |B| at LED 0's
bin; invert the TRUE physical model (generalized Lambertian on a diffuse floor, leds.py; never
the sech model) with an oracle calibration from ``true_amplitudes``:

    |B| ~ h^(m+1) / (h^2 + d^2)^((m+3)/2)   =>   d = sqrt((h^2 + d0^2) (B_true / |B|)^(2/(m+3)) - h^2)

The spread of d over many windows is the noise-limited ranging spread (no model error).

    python -m datasets.sim.noise_profile            # prints the table quoted in the docs
"""
from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from .leds import aliased_bin
from .render import World, true_amplitudes
from .scenario import load_scenario


def ranging_spread(d0_m: float, *, poi_px: int = 32, n_windows: int = 100, n_frames: int = 50, seed: int = 0,
                   material: str = "white_mat", scenario: str = "paper-ranging", led_power_w: float | None = None) -> dict:
    """Statistics of the range estimate at ``d0_m`` over ``n_windows`` independent windows."""
    sc = load_scenario(scenario)
    w, h = sc.camera.resolution
    half = max(poi_px // 2, sc.camera.coarse_step_px)
    half += (-half) % (sc.camera.coarse_step_px // 2 or 1)
    cam = replace(sc.camera, windows_px=((w // 2, h // 2),), window_half_px=half)
    room = replace(sc.room, floor_default=material, zones=())
    if led_power_w is not None:
        room = replace(room, led_power_w=led_power_w)
    sc = replace(sc, camera=cam, room=room)
    rng = np.random.default_rng(seed)
    world = World(sc, rng=rng)
    led = world.sources[0]
    ux, uy = 3.0 / np.hypot(3.0, 3.5), 3.5 / np.hypot(3.0, 3.5)  # paper-ranging's direction
    p = np.array([led.position_m[0] + d0_m * ux, led.position_m[1] + d0_m * uy, 1.15])
    R = np.eye(3)
    u0, v0 = w // 2 - poi_px // 2, h // 2 - poi_px // 2
    b_true = true_amplitudes(world, R, p, (u0, v0, poi_px, poi_px))[0]
    q = aliased_bin(led.frequency_hz, cam.rate_hz, n_frames)
    m, hh = led.lambertian_m, led.position_m[2]
    est = []
    for k in range(n_windows):
        vals = np.empty(n_frames)
        for n in range(n_frames):
            t = (k * n_frames + n) / cam.rate_hz + (rng.normal(0.0, cam.frame_jitter_s) if cam.frame_jitter_s else 0.0)
            img = world.render(t, R, p, rng=rng)
            vals[n] = img[v0:v0 + poi_px, u0:u0 + poi_px].mean()
        B = abs(np.fft.fft(vals)[q]) / n_frames
        est.append(np.sqrt(max((hh**2 + d0_m**2) * (b_true / B) ** (2.0 / (m + 3.0)) - hh**2, 0.0)))
    est = np.array(est)
    err = est - d0_m
    return {"d0_m": d0_m, "poi_px": poi_px, "material": material, "std_m": float(est.std(ddof=1)),
            "mean_error_m": float(err.mean()), "p90_abs_error_m": float(np.percentile(np.abs(err), 90)),
            "b_true_dn": float(b_true)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    print("d0_m poi_px material std_m mean_error_m p90_abs_error_m b_true_dn")
    rows = [(1.0, n, "white_mat") for n in (1, 4, 8, 16, 32, 64)]
    rows += [(d, 32, mat) for mat in ("white_mat", "gray_mat", "matte_wood", "marble", "black_mat")
             for d in (0.5, 1.0, 2.0, 3.0)]
    for d0, n, mat in rows:
        r = ranging_spread(d0, poi_px=n, n_windows=args.windows, seed=args.seed, material=mat)
        print(f"{d0:.1f} {n} {mat} {r['std_m']:.4f} {r['mean_error_m']:+.4f} {r['p90_abs_error_m']:.4f} {r['b_true_dn']:.2f}")
    return 0


if __name__ == "__main__":
    from datasets.errors import run_main

    raise SystemExit(run_main(main, "python -m datasets.sim.noise_profile"))
