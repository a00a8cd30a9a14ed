"""Shared test set-up: make tests/ importable (for conformance.py) and locate ../shared."""
from __future__ import annotations

import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))

from tools.blas import limit_blas_threads  # noqa: E402

limit_blas_threads()  # one BLAS thread, as the refrec command runs (tools/blas.py)
