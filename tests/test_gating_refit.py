"""The shadow-edge refit of the gated VLP (vlp.shadow.visibility_profiles, shadow_edges,
refit_shadow_edges): a walker's shadow edge crossing a POI inside the 1-s window is a step of
that POI's DC level, whose spectrum (~1/q) leaks into every LED bin of the POI (LED 0 aliases
to bin 1 at 50 fps).  The refit puts the predicted visibility into the least-squares design."""
from __future__ import annotations

import numpy as np

from vlp.shadow import refit_shadow_edges, shadow_edges, visibility_profiles

F_LED = np.array([101.0, 106.0, 113.0, 120.0])  # the paper room's LEDs: bins 1, 6, 13, 20 at 50 fps
F_NOISE = np.array([3.0, 10.0, 17.0, 24.0])
W = 2.0 * np.pi * np.concatenate([F_LED, F_NOISE])


def test_visibility_profiles_interpolate_between_pose_instants():
    t_pose = np.array([0, 100, 200])
    blocked = np.zeros((3, 2, 2), bool)
    blocked[2, 0, 1] = True  # pair (0, 1) blocked at the last instant only
    blocked[:, 1, 0] = True  # pair (1, 0) blocked throughout
    v = visibility_profiles(t_pose, blocked, np.array([-50, 0, 100, 150, 175, 200, 260]))
    assert v.shape == (7, 2, 2)
    np.testing.assert_allclose(v[:, 0, 1], [1.0, 1.0, 1.0, 0.5, 0.25, 0.0, 0.0])
    np.testing.assert_allclose(v[:, 1, 0], 0.0)
    np.testing.assert_allclose(v[:, 0, 0], 1.0)
    e = shadow_edges(v)
    assert e.tolist() == [[False, True], [False, False]]


def _window(rng, n=50, jitter_s=2e-4):
    tau = np.arange(n) / 50.0 + rng.normal(0.0, jitter_s, n)
    return tau


def _poi_signal(tau, vis, dc, amp, phase, level=40.0, noise=0.02, rng=None):
    """x(t) = level + sum_k v_k(t) (D_k + A_k cos(w_k t + phi_k)) + white noise."""
    x = np.full(len(tau), level)
    for k in range(len(F_LED)):
        x += vis[:, k] * (dc[k] + amp[k] * np.cos(W[k] * tau + phase[k]))
    return x + (0.0 if rng is None else rng.normal(0.0, noise, len(tau)))


def test_refit_recovers_every_led_tone_under_a_moving_shadow():
    rng = np.random.default_rng(11)
    tau = _window(rng)
    dc = np.array([20.0, 18.0, 15.0, 12.0])
    amp = np.array([2.0, 1.8, 1.5, 1.2])  # tones 10 % of each LED's light
    phase = rng.uniform(-np.pi, np.pi, 4)
    vis = np.ones((50, 2, 4))
    vis[30:, 0, 2] = 0.0  # POI 0: LED 2 shadowed from frame 30 on (the body walks into it)
    vis[:, 1, 3] = 0.0  # POI 1: LED 3 shadowed throughout (no edge: left to the base spectrum)
    xs = np.column_stack([_poi_signal(tau, vis[:, i], dc, amp, phase, rng=rng) for i in range(2)])
    B, poi = refit_shadow_edges(xs, tau, W, 4, vis)
    assert poi.tolist() == [True, False]
    assert np.all(np.isnan(B[1]))
    a = 2.0 * np.abs(B[0, :4])
    np.testing.assert_allclose(a, amp, rtol=0.02)  # LED 2 too: its tone while it was visible
    assert np.all(2.0 * np.abs(B[0, 4:]) < 0.03)  # noise bins back at the noise (std 0.02)
    # the base fit (constant level, unit tones) on the same samples: the step leaks into LED 0's
    # bin 1 and the noise bins
    A = np.column_stack([np.ones(50)] + [f(w * tau) for w in W for f in (np.cos, np.sin)])
    c = np.linalg.lstsq(A, xs[:, 0], rcond=None)[0][1:].reshape(-1, 2)
    base = np.hypot(c[:, 0], c[:, 1])
    # measured: 9.31, 0.59, 0.97, 1.26 for the LEDs (2.0, 1.8, 1.5, 1.2), 0.29-1.70 at the noise bins
    assert abs(base[0] - amp[0]) > amp[0] and abs(base[1] - amp[1]) > 0.5 * amp[1], base
    assert np.min(base[4:]) > 0.2, base  # every noise bin sees the step too


def test_refit_drops_the_tone_of_an_led_blocked_through_the_window():
    rng = np.random.default_rng(5)
    tau = _window(rng)
    dc = np.array([20.0, 18.0, 15.0, 12.0])
    amp = np.array([2.0, 1.8, 1.5, 1.2])
    phase = rng.uniform(-np.pi, np.pi, 4)
    vis = np.ones((50, 1, 4))
    vis[:20, 0, 0] = 0.0  # LED 0 comes out of the shadow at frame 20
    vis[:, 0, 1] = 0.0  # LED 1 blocked throughout
    xs = _poi_signal(tau, vis[:, 0], dc, amp, phase, rng=rng)[:, None]
    B, poi = refit_shadow_edges(xs, tau, W, 4, vis)
    assert poi.tolist() == [True]
    assert B[0, 1] == 0
    np.testing.assert_allclose(2.0 * np.abs(B[0, [0, 2, 3]]), amp[[0, 2, 3]], rtol=0.03)
    # the phase of a refitted tone is the tone's own
    np.testing.assert_allclose(np.angle(B[0, 2]), np.angle(np.exp(1j * phase[2])), atol=0.03)


def test_shadow_walk_gate_is_the_tracker_gate_with_the_refit():
    from dataclasses import replace

    from tools.experiments import shadow_walk

    vcfg = shadow_walk.receiver_config("tracker")
    g = shadow_walk.shadow_gating(vcfg)
    base = shadow_walk.default_gating(vcfg)
    assert g.shadow_refit and not base.shadow_refit
    assert replace(g, shadow_refit=False) == base
