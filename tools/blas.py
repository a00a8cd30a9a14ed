"""One BLAS thread per process for the command line, the demo, the tests and the soak.

The tracker's linear algebra is small (a 60 x 46 ``pinv``, 15- to 18-state Kalman updates, LM
steps of a few dozen parameters).  OpenBLAS splits even such calls over every core, and on a
loaded 2-core machine its threads then wait on each other: in session 11's profile of the
gated replay one such ``pinv`` took 45 ms with the default threads against 0.7 ms with one,
and the whole replay of paper-walk (20 s, the materials gate) took 29.3 s of wall time and
50.5 s of CPU against 25.6 s and 25.2 s (docs/speed.md).

``limit_blas_threads`` sets the thread-count variables that BLAS libraries read when they are
loaded (so libraries loaded later, and child processes such as ``refrec live``'s VLP process,
get one thread) and limits the BLAS libraries already loaded through threadpoolctl (a notebook
that imported numpy first, the ``python -m tools...`` scripts).  A value the user has set in
``OPENBLAS_NUM_THREADS`` / ``MKL_NUM_THREADS`` is kept, and then nothing is limited at run
time, so ``OPENBLAS_NUM_THREADS=2 refrec ...`` still chooses otherwise.
"""
from __future__ import annotations

import os
import sys

BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def limit_blas_threads(threads: int = 1) -> int | None:
    """Set every unset variable of ``BLAS_THREAD_VARIABLES`` to ``threads``; when numpy is
    already loaded and the user set none of them, limit its loaded BLAS libraries to
    ``threads`` (threadpoolctl).  Returns the thread count the loaded BLAS now uses (None when
    numpy is not loaded yet: it will read the variables when it loads)."""
    user_set = any(name in os.environ for name in BLAS_THREAD_VARIABLES)
    for name in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(name, str(int(threads)))
    if "numpy" not in sys.modules:
        return None
    from threadpoolctl import threadpool_info, threadpool_limits

    if not user_set:
        threadpool_limits(limits=int(threads), user_api="blas")
    counts = [int(i["num_threads"]) for i in threadpool_info() if i.get("user_api") == "blas"]
    return max(counts) if counts else None
