"""The VLP stage of the live tracker: frames in, ``VlpResult``s out.

Modes (``TrackerConfig.vlp_mode``):

- ``"sync"``: ``VlpEstimator.push`` with ``hop`` -- exactly the offline ``run_vlp``; each
  solve runs on the caller's thread and blocks it.
- ``"thread"`` (live default) and ``"process"``: every frame still goes through
  ``VlpEstimator.push`` on the caller's thread (POI means + sliding DFT, well under a ms).  When
  ``hop`` frames have passed since the last solve and the solver is idle, the estimator itself
  is snapshot (pickled: ~100 kB, under a ms) and the copy's ``VlpEstimator.estimate()`` -- the
  very code of the offline replay -- runs elsewhere on that window.  A busy solver skips
  windows (counted).  (The copy's warm start of the next floor fit is not carried back: it
  only speeds up calibrated models.)
  ``"process"`` solves in one worker process (spawned at start, so the solve never holds this
  process's GIL: the receivers and the tracking loop keep their pace); ``"thread"`` on a
  worker thread (no process, but the solve competes for the GIL).  The estimator's hop is set
  out of reach, so ``push`` solves inline only the first full window after a (re)start (while
  the worker process warms up).
"""
from __future__ import annotations

import pickle
import threading
import time
from collections import deque
from dataclasses import replace
from typing import Any

import numpy as np

from datasets.errors import ConfigError

NEVER = 10**12  # a hop no window count reaches
MODES = ("sync", "thread", "process")

# ---- the solve, importable by a spawned worker process ----------------------------------------

def solve_snapshot(estimator):
    """``VlpEstimator.estimate()`` of a snapshot of the estimator (its current window)."""
    return estimator.estimate()


def _warm_up() -> bool:
    """Import the VLP code in the worker process before the first window needs it."""
    import vlp.estimator  # noqa: F401

    return True


class VlpStage:
    """``push(t_ns, frame)``; ``take()`` -> [(VlpResult, t_ns of the frame that closed its window)]."""

    def __init__(self, room, camera, vlp_config, *, mode: str = "thread", hop: int = 5,
                 deadline_s: float = 86400.0):
        from vlp.estimator import VlpEstimator

        if mode not in MODES:
            raise ConfigError(f"VLP mode must be one of {MODES}, got {mode!r}")
        self._VlpEstimator = VlpEstimator
        self.room, self.camera, self.mode, self.hop = room, camera, mode, int(hop)
        self.config = replace(vlp_config, hop=self.hop if mode == "sync" else NEVER)
        self.n_window = self.config.window_frames
        self._lock = threading.Lock()
        self._results: deque = deque()
        self._deadline = time.monotonic() + deadline_s
        self.counts = {"solved": 0, "skipped_busy": 0, "worker_errors": 0}
        self.solve_ms: deque[float] = deque(maxlen=5000)  # submit -> result in hand (worker modes)
        self._submit_t = 0.0
        self.restart()
        # thread mode
        self._job = None
        self._job_ready = threading.Condition(self._lock)
        self._busy = False
        self._stop = False
        self._thread: threading.Thread | None = None
        # process mode
        self._pool = None
        self._future = None
        self._future_frame_t = 0
        if mode == "process":
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
            # Start the process and its imports now and wait for them: spawning while the streams
            # run would starve them (seconds of imports on a busy machine).
            self._pool.submit(_warm_up).result(timeout=180.0)

    def restart(self) -> None:
        """A new window (after a frame hole); results in flight are still delivered."""
        self._est = self._VlpEstimator(self.room, self.camera, self.config)
        self._n = 0
        self._last_solve = 0

    def push(self, t_ns: int, frame: np.ndarray) -> None:
        r = self._est.push(int(t_ns), frame)
        self._n += 1
        if r is not None:  # sync mode, or the first window after a (re)start
            self.counts["solved"] += 1
            self._last_solve = self._n
            with self._lock:
                self._results.append((r, int(t_ns)))
            return
        if self.mode == "sync" or self._n <= self.n_window or self._n - self._last_solve < self.hop:
            return
        if self.busy:
            self.counts["skipped_busy"] += 1
            return
        self._last_solve = self._n
        if self.mode == "process":
            # The pool pickles the estimator at submit: the worker solves this window, and the
            # worker keeps no state between jobs.
            self._submit_t = time.perf_counter()
            self._future = self._pool.submit(solve_snapshot, self._est)
            self._future_frame_t = int(t_ns)
            return
        self._submit_t = time.perf_counter()
        snapshot = pickle.loads(pickle.dumps(self._est, protocol=pickle.HIGHEST_PROTOCOL))
        with self._lock:
            self._job = (snapshot, int(t_ns))
            self._busy = True
            self._job_ready.notify()
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name="VlpWorker", daemon=True)
            self._thread.start()

    @property
    def busy(self) -> bool:
        if self.mode == "process":
            self._collect()
            return self._future is not None
        with self._lock:
            return self._busy

    def _collect(self) -> None:
        fut = self._future
        if fut is None or not fut.done():
            return
        self._future = None
        try:
            r = fut.result()
        except Exception:  # noqa: BLE001 -- a failed solve is a missing fix, not a dead tracker
            self.counts["worker_errors"] += 1
            return
        self.counts["solved"] += 1
        self.solve_ms.append((time.perf_counter() - self._submit_t) * 1e3)
        with self._lock:
            self._results.append((r, self._future_frame_t))

    def take(self) -> list[tuple[Any, int]]:
        if self.mode == "process":
            self._collect()
        with self._lock:
            out = list(self._results)
            self._results.clear()
        return out

    def close(self) -> None:
        with self._lock:
            self._stop = True
            self._job_ready.notify()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(5.0)
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def _work(self) -> None:
        while True:
            with self._lock:
                while self._job is None and not self._stop and time.monotonic() < self._deadline:
                    self._job_ready.wait(0.1)
                if self._stop or self._job is None:
                    return
                job, self._job = self._job, None
            try:
                r = solve_snapshot(job[0])
            except Exception:  # noqa: BLE001 -- a failed solve is a missing fix, not a dead tracker
                r = None
            with self._lock:
                self._busy = False
                if r is None:
                    self.counts["worker_errors"] += 1
                else:
                    self.counts["solved"] += 1
                    self.solve_ms.append((time.perf_counter() - self._submit_t) * 1e3)
                    self._results.append((r, job[1]))
