"""TUM trajectory files (../shared/docs/RECORDING.md, "Trajectory output"): the format evo reads.

Split out of ``datasets.recording`` (which re-exports both functions)."""
from __future__ import annotations

from decimal import ROUND_HALF_EVEN, Context, Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from datasets.csvio import INT64_MAX, INT64_MIN, read_text, text_lines
from datasets.errors import RecordingError
from datasets.records import Trajectory


def write_tum(path: str | Path, traj: Trajectory) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(traj)
    if traj.q_wxyz is None:
        q_xyzw = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        head = [f"# {traj.name}: position-only estimator; quaternions are identity placeholders"]
    else:
        q_xyzw = np.asarray(traj.q_wxyz)[:, [1, 2, 3, 0]]
        head = [f"# {traj.name}"]
    head.append("# t_s x y z qx qy qz qw (room frame, R_world_from_body)")
    rows = []
    for t, p, q in zip(np.asarray(traj.t_ns, dtype=np.int64), traj.p_m, q_xyzw):
        sign = "-" if t < 0 else ""
        seconds, nanos = divmod(abs(int(t)), 1_000_000_000)
        rows.append(f"{sign}{seconds}.{nanos:09d} " + " ".join(repr(float(v)) for v in (*p, *q)))
    path.write_text("\n".join(head + rows) + "\n", encoding="utf-8")
    return path


_NS_CONTEXT = Context(prec=40)  # seconds -> ns exactly for any TUM timestamp that fits int64 (19 digits)


def read_tum(path: str | Path, name: str | None = None) -> Trajectory:
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, "missing file")
    t, p, q = [], [], []
    position_only = False
    for index, line in enumerate(text_lines(read_text(path)), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            position_only |= "position-only" in s
            continue
        cells = s.split()
        if len(cells) != 8:
            raise RecordingError(path, f"expected 8 values 't x y z qx qy qz qw', got {len(cells)}", index)
        try:
            seconds = Decimal(cells[0])  # exact decimal text: "12.000000005", evo's "1.403636580013555527e+09"
            values = [float(c) for c in cells[1:]]
        except (InvalidOperation, ValueError):
            raise RecordingError(path, "malformed number", index) from None
        if not seconds.is_finite() or not np.all(np.isfinite(values)):
            raise RecordingError(path, "non-finite number", index)
        if seconds.adjusted() >= 10:  # |t| >= 1e10 s, before any arithmetic (int64 ns end at 9.22e9 s)
            raise RecordingError(path, f"timestamp {cells[0]} s does not fit in 64-bit nanoseconds", index)
        t_ns = int(_NS_CONTEXT.multiply(seconds, 1_000_000_000).to_integral_value(rounding=ROUND_HALF_EVEN))  # nearest ns
        if not INT64_MIN <= t_ns <= INT64_MAX:
            raise RecordingError(path, f"timestamp {cells[0]} s does not fit in 64-bit nanoseconds", index)
        if t and t_ns <= t[-1]:
            raise RecordingError(path, "timestamp does not increase", index)
        t.append(t_ns)
        p.append(values[0:3])
        q.append([values[6], values[3], values[4], values[5]])
    q_arr = None if position_only else np.array(q, dtype=float).reshape(-1, 4)
    return Trajectory(name or path.stem, np.array(t, dtype=np.int64), np.array(p, dtype=float).reshape(-1, 3), q_arr)
