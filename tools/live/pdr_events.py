"""The events of ``tools.live.pdr_tracker.PdrLiveTracker``: the fixes and steps after its
checkpoint, their order (``run_pdr_fused``'s), and which cached states can stand for them.

Pure functions on frozen records, split out of the tracker: the tracker's module docstring says
how the checkpoint, the head and the replay use them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from datasets.records import PoseMeasurement
from fusion.pdr_holes import walk_over_hole  # noqa: F401 (re-exported: one implementation, offline too)
from tools.live.pdr_state import PdrState

FIX, STEP = 0, 1  # at equal instants a fix goes first (run_pdr_fused: fixes with t_fix <= t_step)
HOLE = 2  # a bridged IMU hole (``tools.live.pdr_state.apply_hole``), at the last sample before it


@dataclass(frozen=True)
class LiveStep:
    t_ns: int
    start_t_ns: int
    length_m: float
    heading_rad: float  # room frame
    final: bool


@dataclass(frozen=True)
class DoneEvent:
    """One event replayed after the checkpoint and the filter state after it."""

    kind: int
    item: Any  # FixEntry | LiveStep
    state: PdrState
    outcome: str | None  # fixes: "accepted" | "gated" | "reanchor"
    split_by: Any = None  # fixes with split_steps_at_fixes: the next step the state was split at


OUTCOME_COUNT = {"accepted": "fixes_accepted", "gated": "fixes_gated", "reanchor": "fixes_reanchored",
                  "tilt": "fixes_tilt_rejected"}


@dataclass(frozen=True)
class FixEntry:
    t_ns: int  # where it is applied (its instant, or the checkpoint for a late fix)
    seq: int
    fix: PoseMeasurement
    frame_t_ns: int | None
    R_ahrs: np.ndarray | None  # room-frame AHRS attitude at the fix's instant
    unsplit: bool = False  # committed before its step was final (``max_pending_fixes``): not split


@dataclass(frozen=True)
class HoleEntry:
    """A bridged IMU hole: ``t_ns`` the last sample before it (or the checkpoint, if later),
    ``hole_ns`` its length (the interval between the samples around it), the walk predicted over
    it and the turn-rate bound of its inflation (``tools.live.pdr_state.apply_hole``)."""

    t_ns: int
    hole_ns: int
    length_m: float = 0.0  # the walk predicted over it (``apply_hole``; 0: standing)
    heading_rad: float = 0.0  # its heading, room frame (the last step's)
    turn_bound_rad_s: float = 0.0  # the inflation's w (``tools.live.pdr_state.hole_turn_bound_rad_s``)
    unsplit: bool = True  # (``split_steps``: never split; ``_commit``: never holds a commit back)


def qz_times(angle: float, q_wxyz: np.ndarray) -> np.ndarray:
    """q_z(angle) (x) q: a rotation about world z composed with q (Hamilton product, Sola (2017)
    eq. 12, with q_z = (cos a/2, 0, 0, sin a/2)): the quaternion of Rz(angle) R(q), without
    scipy's per-call overhead."""
    c, s = np.cos(0.5 * angle), np.sin(0.5 * angle)
    w, x, y, z = q_wxyz
    return np.array([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w])


def events_in_order(fixes, steps, holes=()) -> list[tuple[int, int, Any]]:
    """(t_ns, kind, item) of the pending fixes (``FixEntry``), the final and provisional steps
    (``LiveStep``) and the bridged holes (``HoleEntry``), in the order ``run_pdr_fused`` applies
    them (a fix at or before a step's instant goes first; fixes at one instant in arrival order;
    a hole after the fixes and the step at its instant)."""
    events = [(e.t_ns, FIX, e) for e in fixes]
    events += [(st.t_ns, STEP, st) for st in steps]
    events += [(h.t_ns, HOLE, h) for h in holes]
    events.sort(key=lambda ev: (ev[0], ev[1], ev[2].seq if ev[1] == FIX else 0))
    return events


def same_step(a: LiveStep | None, b: LiveStep | None) -> bool:
    """Final steps (or none): the very same; provisional steps: the same peak, length and
    heading within 0.1 mm / 0.1 mrad (they move a little as samples come in; the head is an
    output, not the record)."""
    if a is b:
        return True
    if a is None or b is None:
        return False
    return (not a.final and not b.final and a.t_ns == b.t_ns and a.start_t_ns == b.start_t_ns
            and abs(a.length_m - b.length_m) <= 1e-4 and abs(a.heading_rad - b.heading_rad) <= 1e-4)


def same_event(done: DoneEvent, kind: int, item: Any, split_by: LiveStep | None) -> bool:
    """Can the cached state after ``done`` stand for ``item``?  Fixes: the very same, split at
    the same next step (``same_step``; split off: None); steps: ``same_step``."""
    if done.kind != kind:
        return False
    if kind == HOLE:
        return done.item is item
    if kind == FIX:
        return done.item is item and same_step(done.split_by, split_by)
    return same_step(done.item, item)


def guessed_step(events: list[tuple[int, int, Any]], last_committed: LiveStep | None,
                 standing_since_ns: int | None = None) -> LiveStep | None:
    """The head's stand-in for the step after the last one detected (split at fixes newer
    than every step): the last step again (among ``events``, else ``last_committed``), one
    period (peak minus start) after it; of length 0 when the stop model finds the phone
    standing since ``standing_since_ns``, at or after that step (an open still stretch: the
    walker stopped, and a fix from the stop must not walk the head on).  It moves the head to
    the newest fix's instant only: such fixes are not committed before their real step is
    final (the tracker's ``_commit``)."""
    last = next((item for _, kind, item in reversed(events) if kind == STEP), last_committed)
    if last is None:
        return None
    period = max(last.t_ns - last.start_t_ns, 1)
    standing = standing_since_ns is not None and standing_since_ns >= last.t_ns
    return LiveStep(last.t_ns + period, last.t_ns, 0.0 if standing else last.length_m, last.heading_rad, False)


def split_steps(events: list[tuple[int, int, Any]], last_committed: LiveStep | None,
                enabled: bool, standing_since_ns: int | None = None) -> list[LiveStep | None]:
    """Per event: with ``split_steps_at_fixes`` (``enabled``), for a fix not ``unsplit``, the
    next step after it among the events (``guessed_step`` after the last one, with
    ``standing_since_ns``); None for the rest."""
    out: list[LiveStep | None] = [None] * len(events)
    if not enabled:
        return out
    nxt = guessed_step(events, last_committed, standing_since_ns)
    for j in range(len(events) - 1, -1, -1):
        _, kind, item = events[j]
        if kind == STEP:
            nxt = item
        elif not item.unsplit:
            out[j] = nxt
    return out
