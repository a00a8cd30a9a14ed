"""One BLAS thread per process for the command line, the demo and the tests.

The tracker's linear algebra is small (a 60 x 46 ``pinv``, 15- to 18-state Kalman updates, LM
steps of a few dozen parameters).  OpenBLAS splits even such calls over every core, and on a
loaded 2-core machine its threads then wait on each other: in session 11's profile of the
gated replay one such ``pinv`` took 45 ms with the default threads against 0.7 ms with one,
and the whole replay of paper-walk (20 s, the materials gate) took 29.3 s of wall time and
50.5 s of CPU against 25.6 s and 25.2 s (README "Speed").

``limit_blas_threads`` sets the thread-count variables the BLAS libraries read when they are
loaded, so it acts only if it runs before numpy is imported (the ``refrec`` entry point, the
demo and the tests' conftest call it first).  A value the user has set is kept, so
``OPENBLAS_NUM_THREADS=2 refrec ...`` still chooses otherwise.  Child processes (``refrec
live``'s VLP process) inherit it.
"""
from __future__ import annotations

import os
import sys

BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def limit_blas_threads(threads: int = 1) -> bool:
    """Set every variable of ``BLAS_THREAD_VARIABLES`` that is unset to ``threads``; False when
    numpy was already imported (then the setting cannot reach its BLAS in this process)."""
    for name in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(name, str(int(threads)))
    return "numpy" not in sys.modules
