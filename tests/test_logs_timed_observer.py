"""``tools.logs.observer.TimedObserver`` (the bench's per-writer timing): hooks are forwarded and
timed, the timing wrapper is built once per hook (not per call), plain attributes are read live."""
from __future__ import annotations

import time

from tools.logs.observer import TimedObserver


class _Busy:
    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.counts = {"a": 1}

    def on_poi_intensities(self, t_ns, means, layout):
        end = time.process_time() + 0.02  # 20 ms of CPU inside the hook
        spins = 0
        while time.process_time() < end:
            spins += 1
        self.calls.append((t_ns, means, layout))
        return "done"

    def wants_frame(self, t_ns):
        return t_ns % 2 == 0

    def close(self):
        self.calls.append("closed")


def test_timed_observer_forwards_times_and_caches_the_wrappers():
    inner = _Busy()
    timed = TimedObserver(inner)
    assert timed.on_poi_intensities(5, [1.0], {"k": 1}) == "done"
    hook = timed.on_poi_intensities
    assert timed.on_poi_intensities is hook  # one wrapper, built at the first look-up
    hook(6, [2.0], {})
    assert inner.calls == [(5, [1.0], {"k": 1}), (6, [2.0], {})]
    # the hooks burn 2 x 20 ms of this process's CPU (process_time); wall time only has to be
    # counted: its relation to CPU time depends on the machine (seen: wall half the CPU time)
    assert 0.035 <= timed.cpu_seconds < 1.0 and timed.seconds > 0.0
    spent = timed.cpu_seconds
    assert timed.wants_frame(4) and not timed.wants_frame(3)  # not a hook: not timed
    assert timed.cpu_seconds == spent
    inner.counts = {"b": 2}  # a plain attribute is read from the inner observer each time
    assert timed.counts == {"b": 2}
    timed.close()
    assert inner.calls[-1] == "closed"
