"""``tools.blas.limit_blas_threads``: one BLAS thread unless the user chose otherwise."""
from __future__ import annotations

import subprocess
import sys

from tools.blas import BLAS_THREAD_VARIABLES, limit_blas_threads


def test_sets_unset_variables_and_keeps_the_users(monkeypatch):
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")
    import os

    import numpy  # noqa: F401 (loaded: the setting comes too late for its BLAS here)

    reaches = limit_blas_threads()
    assert os.environ["OPENBLAS_NUM_THREADS"] == "1"
    assert os.environ["MKL_NUM_THREADS"] == "3"
    assert reaches is False
    assert set(BLAS_THREAD_VARIABLES) == {"OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"}


def test_the_refrec_entry_point_sets_it_before_numpy_loads():
    """A fresh interpreter: ``tools.cli`` imports no numpy, so ``main`` reaches the BLAS."""
    code = ("import os, sys; os.environ.pop('OPENBLAS_NUM_THREADS', None); "
            "import tools.cli; assert 'numpy' not in sys.modules; "
            "from tools.blas import limit_blas_threads; print(limit_blas_threads(), "
            "os.environ['OPENBLAS_NUM_THREADS'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "1"]
