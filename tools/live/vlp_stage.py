"""The VLP stage of the live tracker: frames in, ``VlpResult``s out.

Modes (``TrackerConfig.vlp_mode``):

- ``"sync"``: ``VlpEstimator.push`` and ``estimate`` on the caller's thread -- exactly the
  offline ``run_vlp`` on the same frames; each solve blocks the caller.
- ``"thread"`` (live default) and ``"process"``: every frame still goes through
  ``VlpEstimator.push`` on the caller's thread (POI means + sliding DFT, well under a ms).  When
  a window to solve closes and the solver is idle, the estimator itself is snapshot (pickled:
  ~100 kB, under a ms) and the copy's ``VlpEstimator.estimate()`` -- the very code of the
  offline replay -- runs elsewhere on that window.  A busy solver skips windows (counted).
  ``"process"`` solves in one worker process (spawned at start, so the solve never holds this
  process's GIL: the receivers and the tracking loop keep their pace); ``"thread"`` on a
  worker thread (no process, but the solve competes for the GIL).  The first full window after
  a (re)start is solved inline (while the worker process warms up).

Parity with the offline replay (``VlpStage.push``): the windows solved are the offline ones --
those ending at frame index ``window_frames - 1 + k hop``, the index counted on the camera
period from the first frame -- in every mode, across busy skips and frame holes (a new window
starts at an index that is a multiple of ``hop``).  The copy's warm start of the next floor fit
(the floor points of its solve, ``VlpEstimator.floor_warm_start_xy``) is carried back into the live
estimator before the next snapshot (``carry_warm_start``), as the offline replay's one
estimator carries it from window to window: with a calibrated room the floor fit starts there.
Without these two, live fixes were not the offline ones (no warm start: 61 accepted against 33
in the first 30 s of the soak walk, with PNG or JPEG frames alike, out/live/diag_vlp.py; a
busy skip or a hole shifted every later window off the offline instants).  Given the same
frames and no busy skip, the results are the offline ones bit for bit
(tests/test_live_runner.py).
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

WARM_START_ATTR = "floor_warm_start_xy"  # VlpEstimator's floor-fit warm start (set by estimate())


def solve_snapshot(estimator):
    """(``VlpEstimator.estimate()`` of a snapshot of the estimator (its current window), the
    snapshot's warm start for the next window afterwards)."""
    result = estimator.estimate()
    return result, getattr(estimator, WARM_START_ATTR, None)


def carry_warm_start(estimator, warm) -> None:
    """Give ``estimator`` the warm start a solve of its snapshot left (the offline estimator's
    state after the same solve); a no-op for estimators without one."""
    if hasattr(estimator, WARM_START_ATTR):
        setattr(estimator, WARM_START_ATTR, warm)


def _warm_up() -> bool:
    """Import the VLP code and compile or load its optional numba kernels (``vlp.jit.warm_up``)
    in the process that solves, before the first window needs them (a kernel's first compile
    on a machine takes seconds; a live session must not spend them on its first windows)."""
    from vlp.jit import warm_up

    warm_up()
    return True


class VlpStage:
    """``push(t_ns, frame, gravity=None)``; ``take()`` -> [(VlpResult, t_ns of the frame that closed its window)]."""

    def __init__(self, room, camera, vlp_config, *, mode: str = "thread", hop: int = 5,
                 deadline_s: float = 86400.0):
        from vlp.estimator import VlpEstimator

        if mode not in MODES:
            raise ConfigError(f"VLP mode must be one of {MODES}, got {mode!r}")
        self._VlpEstimator = VlpEstimator
        self.room, self.camera, self.mode, self.hop = room, camera, mode, int(hop)
        if self.hop < 1:
            raise ConfigError(f"VLP hop must be >= 1, got {hop}")
        self.config = replace(vlp_config, hop=NEVER)  # this stage decides when to solve (hop phase)
        self.n_window = self.config.window_frames
        self._period_ns = 1e9 / camera.rate_hz
        self._t_first: int | None = None  # the first frame ever pushed: frame index 0
        self._lock = threading.Lock()
        self._results: deque = deque()
        self._deadline = time.monotonic() + deadline_s
        self.counts = {"solved": 0, "skipped_busy": 0, "worker_errors": 0, "phase_wait": 0, "unaligned": 0}
        self.last_poi_means: tuple[np.ndarray, dict] | None = None  # (P,) means of the newest frame, settings
        self._poi_settings: dict | None = None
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
        self._future_generation = 0
        if mode == "process":
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
            # Start the process and its imports now and wait for them: spawning while the streams
            # run would starve them (seconds of imports on a busy machine).
            self._pool.submit(_warm_up).result(timeout=180.0)
        else:
            _warm_up()  # the kernels of this process (thread and sync modes)

    def _keep_means(self, frame: np.ndarray, means: np.ndarray) -> None:
        """``last_poi_means``: this frame's POI means with the settings they depend on
        (``tools.pipeline.poi_settings``), for the logs (a replay of a live log takes them in
        place of the frames, as it does a replay's log)."""
        if self._poi_settings is None:
            from tools.pipeline import poi_settings

            self._poi_settings = poi_settings(self.config, 8 if frame.dtype == np.uint8 else 16)
        self.last_poi_means = (np.array(means, dtype=float), self._poi_settings)

    def restart(self) -> None:
        """A new window (after a frame hole); results in flight are still delivered (their warm
        start is not carried into the new window)."""
        self._est = self._VlpEstimator(self.room, self.camera, self.config)
        self._n = 0
        self._last_solve = -1  # frame index of the last window solved
        self._generation = getattr(self, "_generation", -1) + 1
        self._warm: tuple[int, Any] | None = None  # (generation, warm start) of the newest solve

    def frame_index(self, t_ns: int) -> int:
        """The frame's index counted from the first frame pushed, on the camera's period."""
        if self._t_first is None:
            self._t_first = int(t_ns)
        return int(round((int(t_ns) - self._t_first) / self._period_ns))

    def push(self, t_ns: int, frame: np.ndarray, gravity: tuple | None = None) -> None:
        """Solve the windows the offline replay solves: those ending at frame index
        ``window_frames - 1 + k hop`` (``run_vlp``: every ``hop`` frames once the first window is
        full).  A new window (start, restart after a hole) starts at an index that is a multiple
        of ``hop`` (the frames before wait, counted in ``phase_wait``), so the phase survives
        holes; a window the busy worker cannot take is skipped, and the next solve is the next
        window of that phase (``skipped_busy``), not the next frame.

        ``gravity``: ``(up_in_body, sigma_rad, window_rotation_rad)`` of the window this frame
        closes, handed to ``VlpEstimator.set_gravity`` before the frame (as the replay's
        ``run_camera_vlp`` does; ``tools.live.gravity``), or None: no prior, no rotation test.
        A worker's snapshot is taken after the push, so it solves with its own window's values."""
        idx = self.frame_index(t_ns)
        if self._n == 0 and idx % self.hop:
            self.counts["phase_wait"] += 1
            self._keep_means(frame, self._est.poi_means_of(frame))  # (logged all the same)
            return
        if gravity is None:
            self._est.set_gravity(None)
        else:
            self._est.set_gravity(*gravity)
        r = self._est.push(int(t_ns), frame)  # a result only when its first window fills (hop NEVER)
        self._keep_means(frame, self._est.last_poi_means)
        self._n += 1
        if self._n < self.n_window:
            return
        aligned = (idx - (self.n_window - 1)) % self.hop == 0 and idx != self._last_solve
        if r is not None or not aligned:
            if r is not None and aligned:  # the first full window, solved inline (all modes)
                self._deliver_inline(r, idx, t_ns)
            elif r is not None:
                self.counts["unaligned"] += 1  # a frame missing inside the first window: not offline's
            return
        if self.mode == "sync":
            self._deliver_inline(self._est.estimate(), idx, t_ns)
            return
        if self.busy:
            self.counts["skipped_busy"] += 1
            return
        self._last_solve = idx
        with self._lock:
            warm, self._warm = self._warm, None
        if warm is not None and warm[0] == self._generation:
            carry_warm_start(self._est, warm[1])
        if self.mode == "process":
            # The pool pickles the estimator at submit: the worker solves this window, and the
            # worker keeps no state between jobs.
            self._submit_t = time.perf_counter()
            self._future = self._pool.submit(solve_snapshot, self._est)
            self._future_frame_t = int(t_ns)
            self._future_generation = self._generation
            return
        self._submit_t = time.perf_counter()
        snapshot = pickle.loads(pickle.dumps(self._est, protocol=pickle.HIGHEST_PROTOCOL))
        with self._lock:
            self._job = (snapshot, int(t_ns), self._generation)
            self._busy = True
            self._job_ready.notify()
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name="VlpWorker", daemon=True)
            self._thread.start()

    def _deliver_inline(self, r, idx: int, t_ns: int) -> None:
        self.counts["solved"] += 1
        self._last_solve = idx
        with self._lock:
            self._results.append((r, int(t_ns)))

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
            r, warm = fut.result()
        except Exception:  # noqa: BLE001 -- a failed solve is a missing fix, not a dead tracker
            self.counts["worker_errors"] += 1
            return
        self.counts["solved"] += 1
        self.solve_ms.append((time.perf_counter() - self._submit_t) * 1e3)
        with self._lock:
            self._results.append((r, self._future_frame_t))
            self._warm = (self._future_generation, warm)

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
                r, warm = solve_snapshot(job[0])
            except Exception:  # noqa: BLE001 -- a failed solve is a missing fix, not a dead tracker
                r = warm = None
            with self._lock:
                self._busy = False
                if r is None:
                    self.counts["worker_errors"] += 1
                else:
                    self.counts["solved"] += 1
                    self.solve_ms.append((time.perf_counter() - self._submit_t) * 1e3)
                    self._results.append((r, job[1]))
                    self._warm = (job[2], warm)
