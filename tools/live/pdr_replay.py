"""The checkpoint / head bookkeeping of ``tools.live.pdr_tracker.PdrLiveTracker``: pure functions.

The tracker keeps a checkpoint (the filter state up to the horizon H) and the events after it
(module docstring of ``pdr_tracker``); these functions compute, from what it passes in,

- ``replay``: the head state, re-applying the events after the checkpoint from the first one
  that changed since the last replay (``DoneEvent`` cache);
- ``n_committable``: how many of the cached events are part of the checkpoint for good at H;
- ``fix_horizon``: the instant before which no fix can still come (H's fix part);
- ``stop_aware_split``: the stop model's final and provisional steps and the step horizon.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from tools.live.pdr_events import FIX, HOLE, STEP, DoneEvent, LiveStep, same_event
from tools.live.pdr_state import FilterSetup, PdrState, apply_fix, apply_hole, apply_step, split_at_fix


def replay(events: list[tuple[int, int, Any]], split_by: list[LiveStep | None], cache: list[DoneEvent],
           ck: PdrState, setup: FilterSetup) -> PdrState:
    """The head: the checkpoint ``ck`` + ``events`` (``events_in_order``; ``split_by`` of
    ``split_steps``), re-applied from the first one that changed since the last replay (the
    states after the others are cached: ``cache`` is updated in place)."""
    i = 0
    while i < len(events) and i < len(cache) and same_event(cache[i], events[i][1], events[i][2], split_by[i]):
        i += 1
    del cache[i:]
    state = cache[-1].state if cache else ck
    for (_, kind, item), nxt in zip(events[i:], split_by[i:]):
        if kind == FIX:
            state = split_at_fix(state, item.t_ns, nxt, setup)
            state, outcome, _ = apply_fix(state, item.fix, setup, item.R_ahrs)
        elif kind == HOLE:
            state, outcome = apply_hole(state, item.t_ns, item.hole_ns * 1e-9, setup, item.length_m,
                                        item.heading_rad, item.turn_bound_rad_s), None
        else:
            state, outcome = apply_step(state, item.t_ns, item.length_m, item.heading_rad, setup), None
        cache.append(DoneEvent(kind, item, state, outcome, nxt))
    return state


def head_step_and_z(cache: list[DoneEvent], last_committed_step: LiveStep | None,
                    z_committed: Any) -> tuple[LiveStep | None, float]:
    """(the head's last step, the median height of the fixes accepted so far: committed and in ``cache``)."""
    last_step = last_committed_step
    z = list(z_committed)
    for done in cache:
        if done.kind == STEP:
            last_step = done.item
        elif done.outcome == "accepted":
            z.append(float(done.item.fix.p_m[2]))
    return last_step, float(np.median(z))


def n_committable(cache: list[DoneEvent], horizon_ns: int, split_steps_at_fixes: bool) -> int:
    """The number of cached events, from the first, that are final at ``horizon_ns`` (no
    provisional step; with ``split_steps_at_fixes`` a split fix's state needs its step final)."""
    n = 0
    for done in cache:
        if done.item.t_ns > horizon_ns or (done.kind == STEP and not done.item.final):
            break
        n += 1
    if split_steps_at_fixes:
        while n and not (cache[n - 1].kind == STEP or cache[n - 1].item.unsplit):
            n -= 1
    return n


def fix_horizon(newest_t_ns: int, last_frame_t: int | None, last_result_t: int | None, live: Any) -> int:
    """No fix still to come describes an instant before this: the newest VLP result (they come
    in time order), or, when results stall, ``max_fix_delay_s`` before the newest frame (a
    window ending at a newer frame is centred later) -- before the newest IMU sample when
    there is no camera or it has been silent for ``max_camera_silence_s`` (IMU clock)."""
    delay = int(live.max_fix_delay_s * 1e9)
    ref = newest_t_ns
    if last_frame_t is not None and newest_t_ns - last_frame_t < live.max_camera_silence_s * 1e9:
        ref = min(newest_t_ns, last_frame_t)
    return max(last_result_t if last_result_t is not None else -(2**62), ref - delay)


def still_now(buf: Any, cfg: Any) -> bool:
    """Stop model: the newest ``stop_window_s`` of the IMU buffer ``buf`` is still (the specific
    force's magnitude varies less than ``stop_accel_std_max_m_s2``)."""
    recent = np.asarray(buf.t_ns) >= buf.t_ns[-1] - int(cfg.stop_window_s * 1e9)
    mag = np.linalg.norm(np.asarray(buf.accel_m_s2)[recent], axis=1)
    return bool(len(mag) > 2 and mag.std() < cfg.stop_accel_std_max_m_s2)


def stop_aware_split(raw_final: list[LiveStep], raw_provisional: list[LiveStep], horizon: int, still: Any,
                     after_ns: int, old_steps: list[LiveStep],
                     cfg: Any) -> tuple[list[LiveStep], list[LiveStep], int]:
    """``stop_model``: the filter's steps after ``after_ns`` (the checkpoint's last step) are
    ``fusion.pdr_stops.stop_aware_steps`` of the PDR steps (final ``raw_final``, then
    ``raw_provisional``) and the still stretches found so far (``still``:
    ``fusion.pdr_online_stops.OnlineStill``); those up to ``final_horizon_ns`` of the detector's
    ``horizon`` are final (the same objects as in ``old_steps`` when unchanged), the rest
    provisional.  Returns (final, provisional, that horizon)."""
    from fusion.pdr_filter import PdrStep
    from fusion.pdr_online_stops import final_horizon_ns
    from fusion.pdr_stops import stop_aware_steps

    raw = raw_final + raw_provisional
    h = final_horizon_ns(np.array([r.t_ns for r in raw_final], np.int64), horizon, still, cfg)
    derived = stop_aware_steps([PdrStep(r.t_ns, r.length_m, r.heading_rad) for r in raw], still.intervals(), cfg)
    start_of = {r.t_ns: r.start_t_ns for r in raw}
    old = {(st.t_ns, st.length_m, st.heading_rad): st for st in old_steps}
    final, provisional, prev_t = [], [], None
    for d in derived:
        t, L, hd = int(d.t_ns), float(d.length_m), float(d.heading_rad)
        if t > after_ns:
            start = start_of.get(t, prev_t if prev_t is not None else t - 500_000_000)
            if t <= h:
                final.append(old.get((t, L, hd)) or LiveStep(t, start, L, hd, True))
            else:
                provisional.append(LiveStep(t, start, L, hd, False))
        prev_t = t
    return final, provisional, h
