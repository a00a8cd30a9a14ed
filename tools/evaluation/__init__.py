"""Trajectory evaluation (issue 6): metrics, plots, the HTML report and run comparison.

``metrics`` is pure maths on typed records; ``plots`` and ``report`` write files; ``compare``
tabulates metrics across runs.  Import the submodules directly (``from tools.evaluation.metrics
import evaluate_run``); this package imports nothing at import time so ``refrec --help`` stays fast.
"""
