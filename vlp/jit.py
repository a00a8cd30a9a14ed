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
