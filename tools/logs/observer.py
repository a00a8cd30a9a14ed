"""The observer protocol: what the replay driver tells a log writer (STYLE.md point 10).

The pipeline (``tools.pipeline.replay``) calls these hooks; the filter and the VLP code never
import a writer, they only receive an ``observer`` argument and call it.  Every hook has a
default that ignores the call, so a writer overrides only what it logs.  Order of calls:

1. ``on_config(dict)``: the resolved configuration (JSON-able).
2. ``on_recording(rec)``: the room, LEDs, camera and IMU models, and the recording's raw
   streams (IMU, frames, truth, vlp0, waypoints).  Writers log the raw streams from here, so a
   log always holds everything a replay needs even if no stage calls ``on_imu``/``on_frame``.
3. During the run, any of ``on_imu``, ``on_frame`` (for the frames ``wants_frame`` asks for), ``on_poi_intensities`` (the VLP stage's
   per-frame input, exact: a log replays from it), ``on_vlp`` (alias ``on_vlp_result``, the
   name ``vlp.estimator.run_vlp`` calls), ``on_filter``, ``on_pdr_step``, ``on_estimate``,
   ``on_message``; or, after a stage, its whole result: ``on_fused_result(FusedResult)`` (one
   ``on_filter`` per fix log, plus the state series) and ``on_pdr_result(PdrResult)`` (one
   ``on_pdr_step`` per step).  At the end ``on_trajectory`` per estimator.
4. ``close()``, which the driver calls in ``finally`` (Ctrl-C leaves a readable file).

``to_jsonable`` is the generic serialiser of results: dataclasses field by field, numpy arrays
to nested lists, non-finite floats to ``None`` (JSON has no NaN), so a new field of a VLP or
PDR result is logged without code here.
"""
from __future__ import annotations

import base64
import contextlib
import dataclasses
import enum
import math
import time
from pathlib import Path
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from datasets.records import Recording, Trajectory


class RunObserver(Protocol):
    def on_config(self, config: Mapping[str, Any]) -> None: ...
    def on_recording(self, rec: Recording) -> None: ...
    def on_imu(self, t_ns: Any, gyro_rad_s: Any, accel_m_s2: Any) -> None: ...
    def on_frame(self, t_ns: int, image: np.ndarray, encoded_png: bytes | None = None) -> None: ...
    def on_poi_intensities(self, t_ns: int, intensity: np.ndarray, layout: Mapping[str, Any]) -> None: ...
    def on_vlp(self, result: Any) -> None: ...
    def on_vlp_result(self, result: Any) -> None: ...
    def on_filter(self, t_ns: int, state: Any, cov: Any = None, innovation: Any = None, nis: float | None = None,
                  accepted: bool | None = None, reason: str | None = None, **extra: Any) -> None: ...
    def on_fused_result(self, result: Any) -> None: ...
    def on_pdr_result(self, result: Any) -> None: ...
    def on_pdr_step(self, step: Any) -> None: ...
    def on_estimate(self, name: str, t_ns: int, p_m: Any, q_wxyz: Any = None, cov_p: Any = None) -> None: ...
    def on_trajectory(self, name: str, traj: Trajectory) -> None: ...
    def on_message(self, topic: str, t_ns: int, payload: Any) -> None: ...
    def close(self) -> None: ...


class Observer:
    """Base class: every hook ignores its call.  Writers override the hooks they log."""

    def on_config(self, config: Mapping[str, Any]) -> None:
        return None

    def on_recording(self, rec: Recording) -> None:
        return None

    def on_imu(self, t_ns: Any, gyro_rad_s: Any, accel_m_s2: Any) -> None:
        """One sample (int, (3,), (3,)) or a batch ((N,), (N, 3), (N, 3))."""
        return None

    def on_frame(self, t_ns: int, image: np.ndarray, encoded_png: bytes | None = None) -> None:
        """A camera frame; ``encoded_png`` (the file's own bytes) saves re-encoding when known."""
        return None

    def wants_frame(self, t_ns: int) -> bool:
        """Whether ``on_frame`` needs the frame of ``t_ns`` (whole), asked before it is decoded.
        Default yes.  A writer that keeps only some frames (previews) says which: the driver
        then decodes the others only as far as the VLP stage reads them (its POI rows) and
        does not pass them to ``on_frame`` (``tools.pipeline.run_camera_vlp``)."""
        return True

    def on_poi_intensities(self, t_ns: int, intensity: np.ndarray, layout: Mapping[str, Any]) -> None:
        """One frame's (P,) POI means as the VLP stage used them; ``layout``: ``poi_layout``,
        ``poi_size_px``, ``linearize``, ``bits`` (what the means depend on besides the frame)."""
        return None

    def on_vlp(self, result: Any) -> None:
        """A VLP window result (any dataclass with ``t_ns``; ``arrival_t_ns`` if known)."""
        return None

    def on_vlp_result(self, result: Any) -> None:
        self.on_vlp(result)

    def on_filter(self, t_ns: int, state: Any, cov: Any = None, innovation: Any = None, nis: float | None = None,
                  accepted: bool | None = None, reason: str | None = None, **extra: Any) -> None:
        """One filter update (or gating decision) at the instant its measurement describes."""
        return None

    def on_fused_result(self, result: Any) -> None:
        """A ``fusion.run.FusedResult``: one ``on_filter`` per fix log (state at the applied time)."""
        traj = result.trajectory
        if not len(traj):
            return
        cov_diag = getattr(result, "cov_diag", None)
        for log in getattr(result, "logs", ()):
            j = int(np.clip(np.searchsorted(traj.t_ns, int(log.applied_t_ns)), 0, len(traj) - 1))
            self.on_filter(int(log.t_ns), filter_state_row(result, j), None if cov_diag is None else cov_diag[j], None,
                           log.nis, log.accepted, log.reason, fix=log)

    def on_pdr_result(self, result: Any) -> None:
        """A ``pdr.tracker.PdrResult``: one ``on_pdr_step`` per step (its log row and events row)."""
        for row in table_rows(getattr(result, "log", None), getattr(result, "steps", None)):
            self.on_pdr_step(row)

    def on_pdr_step(self, step: Any) -> None:
        """A PDR step (any dataclass or mapping with ``t_ns``)."""
        return None

    def on_estimate(self, name: str, t_ns: int, p_m: Any, q_wxyz: Any = None, cov_p: Any = None) -> None:
        return None

    def on_trajectory(self, name: str, traj: Trajectory) -> None:
        """A whole trajectory at once: the default forwards each row to ``on_estimate``.

        Give an estimator's output either row by row (``on_estimate``) or whole, not both: the
        writers log what they are given, so both would log every estimate twice."""
        q = traj.q_wxyz
        cov = traj.cov_p
        for i in range(len(traj)):
            self.on_estimate(name, int(traj.t_ns[i]), traj.p_m[i], None if q is None else q[i],
                             None if cov is None else cov[i])

    def on_message(self, topic: str, t_ns: int, payload: Any) -> None:
        """Anything else a stage wants logged, on a topic of its own."""
        return None

    def close(self) -> None:
        return None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _always(t_ns: int) -> bool:
    return True


class MultiObserver(Observer):
    """Fans every call out to several observers; ``close`` closes all even if one fails."""

    def __init__(self, observers: Sequence[Any]):
        self.observers = tuple(o for o in observers if o is not None)

    def on_config(self, config):
        for o in self.observers:
            o.on_config(config)

    def on_recording(self, rec):
        for o in self.observers:
            o.on_recording(rec)

    def on_imu(self, t_ns, gyro_rad_s, accel_m_s2):
        for o in self.observers:
            o.on_imu(t_ns, gyro_rad_s, accel_m_s2)

    def on_frame(self, t_ns, image, encoded_png=None):
        for o in self.observers:
            o.on_frame(t_ns, image, encoded_png)

    def wants_frame(self, t_ns):
        return any(getattr(o, "wants_frame", _always)(t_ns) for o in self.observers)

    def on_poi_intensities(self, t_ns, intensity, layout):
        for o in self.observers:
            o.on_poi_intensities(t_ns, intensity, layout)

    def on_vlp(self, result):
        for o in self.observers:
            o.on_vlp(result)

    def on_vlp_result(self, result):
        for o in self.observers:
            o.on_vlp_result(result)

    def on_filter(self, t_ns, state, cov=None, innovation=None, nis=None, accepted=None, reason=None, **extra):
        for o in self.observers:
            o.on_filter(t_ns, state, cov, innovation, nis, accepted, reason, **extra)

    def on_fused_result(self, result):
        for o in self.observers:
            o.on_fused_result(result)

    def on_pdr_result(self, result):
        for o in self.observers:
            o.on_pdr_result(result)

    def on_pdr_step(self, step):
        for o in self.observers:
            o.on_pdr_step(step)

    def on_estimate(self, name, t_ns, p_m, q_wxyz=None, cov_p=None):
        for o in self.observers:
            o.on_estimate(name, t_ns, p_m, q_wxyz, cov_p)

    def on_trajectory(self, name, traj):
        for o in self.observers:
            o.on_trajectory(name, traj)

    def on_message(self, topic, t_ns, payload):
        for o in self.observers:
            o.on_message(topic, t_ns, payload)

    def close(self) -> None:
        first: BaseException | None = None
        for o in self.observers:
            try:
                o.close()
            except BaseException as err:  # close the others, then re-raise the first failure
                first = first or err
        if first is not None:
            raise first


class TimedObserver:
    """Wraps an observer and adds up the wall and CPU time spent in its hooks (``seconds``,
    ``cpu_seconds``), e.g. to split a replay's time between the MCAP and RRD writers
    (``refrec bench``).  ``make`` (a writer class or factory) is timed too when given instead
    of a built observer: ``TimedObserver.build(McapRunWriter, path)``."""

    def __init__(self, inner: Any, seconds: float = 0.0, cpu_seconds: float = 0.0):
        self.inner = inner
        self.seconds = seconds
        self.cpu_seconds = cpu_seconds

    @classmethod
    def build(cls, make: Any, *args: Any, **kwargs: Any) -> "TimedObserver":
        start, cpu = time.perf_counter(), time.process_time()
        inner = make(*args, **kwargs)
        return cls(inner, time.perf_counter() - start, time.process_time() - cpu)

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self.inner, name)
        if not callable(attr):
            return attr
        if not (name.startswith("on_") or name == "close"):
            self.__dict__[name] = attr  # (a method of the inner observer: looked up once)
            return attr

        def timed(*args: Any, **kwargs: Any) -> Any:
            start, cpu = time.perf_counter(), time.process_time()
            try:
                return attr(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - start
                self.cpu_seconds += time.process_time() - cpu

        self.__dict__[name] = timed  # built once per hook, not per call (a replay calls some per frame)
        return timed


# --------------------------------------------------------------------------------------------
# generic serialisation


def _float(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _array_to_list(a: np.ndarray) -> Any:
    if a.dtype.kind == "f":
        if np.all(np.isfinite(a)):
            return a.tolist()
        return np.where(np.isfinite(a), a, None).astype(object).tolist()
    if a.dtype.kind == "c":
        return {"real": _array_to_list(a.real), "imag": _array_to_list(a.imag)}
    if a.dtype.kind in "biu":
        return a.tolist()
    return [to_jsonable(v) for v in a.tolist()]


def to_jsonable(value: Any) -> Any:
    """JSON-ready copy of ``value`` (dataclasses as dicts of their fields, arrays as lists)."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, np.bool_):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (float, np.floating)):
        return _float(float(value))
    if isinstance(value, (complex, np.complexfloating)):
        return {"real": _float(value.real), "imag": _float(value.imag)}
    if isinstance(value, np.ndarray):
        return _array_to_list(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)
                if not callable(getattr(value, f.name))}
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, enum.Enum):
        return to_jsonable(value.value)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (bytes, bytearray)):
        return {"base64": base64.b64encode(bytes(value)).decode("ascii")}
    if callable(value):
        return None
    return repr(value)


def _orjson_default(value: Any) -> Any:
    """``to_json_bytes``'s hook for what orjson does not write itself, one level at a time (the
    containers it returns are written by orjson, calling this again for what they hold)."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "fbiu":
            return value.tolist()  # Python numbers: float32 values as their exact doubles; NaN -> null
        if value.dtype.kind == "c":
            return {"real": value.real, "imag": value.imag}
        return to_jsonable(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)  # orjson writes a non-finite float as null, as to_jsonable
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: getattr(value, f.name) for f in dataclasses.fields(value) if not callable(getattr(value, f.name))}
    return to_jsonable(value)


def to_json_bytes(value: Any) -> bytes:
    """Compact JSON of ``to_jsonable(value)``, i.e. the same values after parsing (floats are
    spelled by orjson where it is installed: shortest round trip, e.g. ``1e-05`` as
    ``0.00001``), without building the intermediate lists: about 10x faster on a VLP result."""
    try:
        import orjson
    except ImportError:
        orjson = None
    if orjson is not None:
        # orjson.JSONEncodeError (a TypeError: e.g. non-str dict keys, ints beyond 64 bits)
        # falls through to the standard encoder below
        with contextlib.suppress(TypeError):
            return orjson.dumps(value, default=_orjson_default, option=orjson.OPT_PASSTHROUGH_DATACLASS)
    import json

    return json.dumps(to_jsonable(value), separators=(",", ":"), allow_nan=False).encode("utf-8")


def time_of(obj: Any, name: str = "t_ns") -> int | None:
    """``obj.t_ns`` (attribute or mapping key) as int, or None."""
    value = obj.get(name) if isinstance(obj, Mapping) else getattr(obj, name, None)
    return None if value is None else int(value)


def filter_state_row(result: Any, j: int) -> dict[str, Any]:
    """Row ``j`` of a FusedResult's state series as a dict (trajectory plus velocity and biases)."""
    traj = result.trajectory
    row: dict[str, Any] = {"t_ns": int(traj.t_ns[j]), "p_m": traj.p_m[j]}
    if traj.q_wxyz is not None:
        row["q_wxyz"] = traj.q_wxyz[j]
    for name in ("velocity_m_s", "accel_bias_m_s2", "gyro_bias_rad_s"):
        value = getattr(result, name, None)
        if value is not None:
            row[name] = value[j]
    return row


def table_rows(*tables: Any):
    """Rows of column tables (dataclasses of equal-length arrays), merged per row; needs ``t_ns``."""
    tables = [t for t in tables if t is not None and dataclasses.is_dataclass(t)]
    if not tables:
        return
    n = len(np.asarray(tables[0].t_ns))
    columns: dict[str, np.ndarray] = {}
    for table in tables:
        for f in dataclasses.fields(table):
            value = getattr(table, f.name)
            if isinstance(value, np.ndarray) and value.ndim >= 1 and len(value) == n and f.name not in columns:
                columns[f.name] = value
    for i in range(n):
        yield {name: (int(col[i]) if name.endswith("_ns") else col[i]) for name, col in columns.items()}
