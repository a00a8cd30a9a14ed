"""State/IMU buffer for out-of-sequence updates (issue 4 item 3).

A VLP fix describes the centre of its DFT window, which lies in the past when the fix
arrives (CONVENTIONS.md "Time").  The filter keeps, for the last ``horizon`` seconds, every
step it took (an IMU propagation with its input, or a fix) and the state after it.  A late
fix is inserted at its own time: the IMU step spanning that instant is split in two with the
same input, the state before the insertion point is restored and every later step is replayed.
An in-order run takes exactly the same steps, so both end in the same state to round-off.
"""
from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass, replace

import numpy as np

from datasets.records import PoseMeasurement
from fusion.state import FilterState


@dataclass(frozen=True)
class ImuStep:
    """Propagate to ``t_ns`` with a constant input; then the pseudo-updates flagged here."""

    t_ns: int
    omega_rad_s: np.ndarray
    f_m_s2: np.ndarray
    zero_velocity: bool = False
    nonholonomic: bool = False
    sample_end: bool = True  # False for the first half of a split interval
    step_speed_m_s: float | None = None  # PDR step speed measured at the end of this step

    def first_half(self, t_ns: int) -> "ImuStep":
        return replace(self, t_ns=int(t_ns), zero_velocity=False, nonholonomic=False,
                       sample_end=False, step_speed_m_s=None)


@dataclass(frozen=True)
class FixStep:
    """Apply ``fix`` at ``t_ns`` (its own time, or its arrival time in "at_arrival" mode)."""

    t_ns: int
    index: int  # position of the fix in the caller's sequence (log key)
    fix: PoseMeasurement
    force: bool = False  # accept even if gated (re-anchoring after many rejections)


Step = ImuStep | FixStep


class StateBuffer:
    """Steps of the last ``horizon_ns`` and the filter state after each one."""

    def __init__(self, initial: FilterState, horizon_ns: int):
        self.horizon_ns = int(horizon_ns)
        self._base = initial  # state before steps[0]
        self._steps: list[Step] = []
        self._states: list[FilterState] = []
        self._times: list[int] = []  # steps' t_ns, for bisection

    @property
    def earliest_ns(self) -> int:
        """A fix older than this cannot be inserted any more."""
        return self._base.t_ns

    @property
    def latest(self) -> FilterState:
        return self._states[-1] if self._states else self._base

    def __len__(self) -> int:
        return len(self._steps)

    def append(self, step: Step, state_after: FilterState) -> None:
        self._steps.append(step)
        self._states.append(state_after)
        self._times.append(step.t_ns)

    def trim(self, now_ns: int) -> None:
        """Forget steps ending before ``now_ns - horizon`` (in chunks, to keep appends O(1))."""
        cutoff = int(now_ns) - self.horizon_ns
        if not self._times or self._times[0] >= cutoff:
            return
        n = bisect_left(self._times, cutoff)
        if n >= 64 or n == len(self._times):
            self._base = self._states[n - 1]
            del self._steps[:n]
            del self._states[:n]
            del self._times[:n]

    def rewind(self, t_ns: int) -> tuple[FilterState, list[Step], list[Step]]:
        """Open the buffer at ``t_ns`` for a late fix: (state, pre, post).

        Restore ``state`` (the state after the last step ending at or before ``t_ns``); run
        ``pre`` (the first half of an IMU step spanning ``t_ns``, or nothing), apply the fix,
        then replay ``post``, appending every step again.  The returned steps are removed.
        """
        t_ns = int(t_ns)
        i = bisect_left(self._times, t_ns + 1)  # first step ending after t_ns
        before = self._states[i - 1] if i > 0 else self._base
        post = self._steps[i:]
        del self._steps[i:]
        del self._states[i:]
        del self._times[i:]
        pre: list[Step] = []
        if post and isinstance(post[0], ImuStep) and before.t_ns < t_ns:
            pre.append(post[0].first_half(t_ns))
        return before, pre, post
