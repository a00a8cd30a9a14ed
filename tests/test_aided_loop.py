"""The tracker-aided VLP on rendered walking frames: ``AidedVlpEstimator`` with a known prior
against the same solve with a static window model (``path_samples=1``).  (The loop with the
filter, ``run_gated_fusion(aided=...)``, is tested in ``tests/test_gating_fusion.py``.)

The rendered sequence is that of ``tests/test_gating_walk.py``: paper-walk seed 3, frames from
2.0 s to 4.0 s rendered in memory (the walker's first lane, ~1.2 m/s), a ranging model with the
simulator's fixture parameters (a stand-in for a calibrated room).  The aid gives the true
relative motion over each window and a prediction 0.2 m and 4 deg off the true centre pose,
and the true pose to the body-shadow gate.
"""
from __future__ import annotations


import numpy as np
import pytest
from walkworld import seeded_walk_world

from datasets.frames import matrix_from_euler_ypr
from vlp.aided import AidedConfig, AidedVlpEstimator, PosePrior, WindowMotion
from vlp.config import VlpConfig
from vlp.gated import GatingConfig

T0_S = 1.0  # the recording clock's offset of the rendered frames


class _TruthAid:
    """``vlp.aided.FilterAid``'s interface from the simulator's true path (module doc)."""

    def __init__(self, path):
        self.path = path

    def _pose(self, t_ns):
        s = (np.asarray(t_ns, float) - T0_S * 1e9) / 1e9
        p, R = self.path.pose(np.atleast_1d(s))
        return p, R

    def __call__(self, t_ns):  # the shadow gate's predictor
        p, R = self._pose(t_ns)
        return p[0], R[0]

    def window(self, t_c, t_inst):
        pc, Rc = self._pose(t_c)
        pj, Rj = self._pose(t_inst)
        R_pred = matrix_from_euler_ypr(np.radians(4.0), 0.0, 0.0) @ Rc[0]
        motion = WindowMotion.from_poses(pj, Rj, pc[0], Rc[0])
        motion = WindowMotion(motion.dp_world_m @ (R_pred @ Rc[0].T).T, motion.dR_body, motion.weights)
        return PosePrior(pc[0] + np.array([0.15, -0.13, 0.0]), R_pred, np.eye(3) * 0.09, Rc[0][2].copy()), motion


@pytest.fixture(scope="module")
def rendered():
    ww = seeded_walk_world(3)
    path, world, cam, room, rng_cam = ww.path, ww.world, ww.cam, ww.room, ww.rng_cam
    t = 2.0 + np.arange(100) / cam.rate_hz
    p_all, R_all = path.pose(t)
    head = path.heading(t)
    frames = [world.render(float(t[n]), R_all[n], p_all[n], heading_rad=float(head[n]), rng=rng_cam) for n in range(len(t))]
    t_ns = [int(round((T0_S + t[n]) * 1e9)) for n in range(len(t))]
    return room, cam, path, frames, t_ns


def test_aided_windows_beat_the_static_solve_on_rendered_walking_frames(rendered):
    room, cam, path, frames, t_ns = rendered
    cfg = VlpConfig(hop=10, ranging="nominal", model="lambertian", poi_layout="spread:5x3")
    gating = GatingConfig(candidate_layout="spread:5x3", n_select=15, predict=True, materials=False)
    aid = _TruthAid(path)
    aided = AidedVlpEstimator(room, cam, cfg, gating, aid, AidedConfig(max_sigma_m=None))
    static = AidedVlpEstimator(room, cam, cfg, gating, aid,
                               AidedConfig(path_samples=1, max_sigma_m=None))
    errs = {"aided": [], "static": []}
    for tn, img in zip(t_ns, frames):
        for name, est in (("aided", aided), ("static", static)):
            r = est.push(tn, img)
            if r is not None:
                p_true = aid._pose(r.t_ns)[0][0]
                errs[name].append(np.linalg.norm(r.p_m[:2] - p_true[:2]) if r.p_m is not None else np.inf)
    a, s = np.array(errs["aided"]), np.array(errs["static"])
    assert len(a) == len(s) == 6 and np.all(np.isfinite(a))
    # measured: aided 0.448 0.421 0.579 0.518 0.459 0.541 m, static 0.459 0.452 0.673 0.593 0.500
    # 0.606 m: the motion-aware model is better in every window, but only by 2-14 %: on this lane
    # the unmodelled wall light dominates the error, not the ~1.2 m of motion per window
    assert np.all(a < s)
    assert np.median(a) < 0.92 * np.median(s)
