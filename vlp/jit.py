"""Optional numba compilation of the VLP's loop kernels (session 9).

``compile_kernel(fn)`` returns ``fn`` compiled by numba (``njit``, ``nogil``, cached on disk next
to the source: compiled once per machine, loaded on first use in a process), or None when numba
is not installed (``pip install -e '.[fast]'``) or the environment sets ``REFREC_JIT=0``.  The
callers then run their numpy paths, which give the same results to rounding
(tests/test_vlp_latency_jit.py, tests/test_replayspeed_kernels.py).  The kernels are plain scalar
loops in ``vlp.pose_kernel``, ``vlp.floorpoint_kernel``, ``vlp.joint_kernel`` and
``vlp.spectrum_kernel``; each caller caches its compiled form (``functools.lru_cache``).
"""
from __future__ import annotations

import functools
import os
import types
from typing import Callable


def compile_kernel(fn: Callable, *, helpers: tuple[str, ...] = (), error_model: str | None = None):
    """``fn`` compiled (module doc), or None.  ``helpers``: names of module-level functions ``fn``
    calls, compiled with it (a copy of ``fn`` whose globals name their compiled forms; the
    module's plain-Python functions stay as they are).  ``error_model``: numba's ("numpy": no
    ZeroDivisionError checks, IEEE results)."""
    if os.environ.get("REFREC_JIT", "1") == "0":
        return None
    try:
        import numba
    except ImportError:
        return None
    options = dict(cache=True, nogil=True)
    if error_model is not None:
        options["error_model"] = error_model
    if helpers:
        scope = dict(fn.__globals__)
        scope.update({name: numba.njit(**options)(scope[name]) for name in helpers})
        copy = types.FunctionType(fn.__code__, scope, fn.__name__)
        copy.__qualname__, copy.__module__ = fn.__qualname__, fn.__module__
        fn = copy
    return numba.njit(**options)(fn)


@functools.lru_cache(maxsize=None)
def warm_up(seed: int = 0) -> dict[str, bool]:
    """Compile (the first time on a machine, ~30 s) or load from the disk cache (~0.3 s) every
    kernel now, by solving synthetic windows of a static phone (``vlp.synthetic``: the paper
    room, nominal Lambertian ranging) with the kernels' callers: the tracker's joint set-up
    (envelope re-timing, joint solve, PnP refinement) and a two-stage one with the floor warm
    start.  A live session calls it before its streams start (``tools.live.vlp_stage``), so
    that its first windows do not wait for the compiler.  Returns which kernels now hold a
    compiled signature (all False without numba or with REFREC_JIT=0, and then nothing runs);
    once per process (cached)."""
    from . import floorpoint, joint_fast, pose, spectrum

    getters = {"pnp_refine": pose._jit_refine, "floor_warm": floorpoint._jit_warm,
               "joint_solve": joint_fast._jit_solve, "envelope_timing": spectrum._jit_envelope}
    if all(get() is None for get in getters.values()):
        return {name: False for name in getters}
    import numpy as np

    from .config import VlpConfig
    from .estimator import VlpEstimator
    from .synthetic import paper_camera, paper_room, pose_from_ypr_deg, render_poi_series

    room, camera = paper_room(), paper_camera()
    p, R = pose_from_ypr_deg([1.6, 1.4, 1.2], 30.0, 10.0, -5.0)
    rng = np.random.default_rng(seed)
    base = dict(poi_layout="spread:5x3", model="lambertian", ranging="nominal")
    for cfg in (VlpConfig(**base, method="joint", timing_model="envelope", gravity_sigma_rad=0.02, hop=10,
                          joint_starts=1, floor_warm_start=False),
                VlpConfig(**base, floor_warm_start=True, hop=1)):
        est = VlpEstimator(room, camera, cfg)
        t_ns, x = render_poi_series(room, camera, p, R, est.layout, cfg.window_frames + 2, rng)
        x = x * (1.0 + 0.002 * rng.standard_normal(x.shape))
        if cfg.gravity_sigma_rad is not None:
            est.set_gravity(R.T @ np.array([0.0, 0.0, 1.0]), cfg.gravity_sigma_rad, 0.0)
        for t, row in zip(t_ns, x):
            est.push_intensities(int(t), row)
    return {name: bool(get() is not None and get().signatures) for name, get in getters.items()}
