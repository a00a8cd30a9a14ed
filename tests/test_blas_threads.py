"""``tools.blas.limit_blas_threads``: one BLAS thread unless the user chose otherwise."""
from __future__ import annotations

import subprocess
import sys

from tools.blas import BLAS_THREAD_VARIABLES


def _run(code: str, env_extra: dict | None = None) -> list[str]:
    import os

    env = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
    env.update(env_extra or {})
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=env)
    return out.stdout.split()


def test_before_numpy_the_variables_reach_its_blas():
    """A fresh interpreter: ``tools.cli`` imports no numpy, so ``main`` sets the variables before
    numpy's BLAS loads and reads them."""
    code = ("import os, sys; import tools.cli; assert 'numpy' not in sys.modules; "
            "from tools.blas import limit_blas_threads; print(limit_blas_threads()); "
            "import numpy, threadpoolctl; "
            "print(max(i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas'), "
            "os.environ['OPENBLAS_NUM_THREADS'], os.environ['MKL_NUM_THREADS'])")
    assert _run(code) == ["None", "1", "1", "1"]


def test_after_numpy_the_loaded_blas_is_limited():
    code = ("import numpy, threadpoolctl; from tools.blas import limit_blas_threads; "
            "print(limit_blas_threads(), "
            "max(i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas'))")
    assert _run(code) == ["1", "1"]


def test_a_value_the_user_set_is_kept():
    code = ("import os, numpy, threadpoolctl; from tools.blas import limit_blas_threads; "
            "before = max(i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas'); "
            "print(limit_blas_threads() == before, os.environ['OPENBLAS_NUM_THREADS'], os.environ['MKL_NUM_THREADS'])")
    assert _run(code, {"OPENBLAS_NUM_THREADS": "2"}) == ["True", "2", "1"]
