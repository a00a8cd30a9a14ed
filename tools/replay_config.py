"""The replay's configuration: ``ReplayConfig`` (what ``tools.pipeline.replay`` runs, in the
shape a log records and ``refrec replay --config`` overrides), its defaults per motion preset,
and ``dataclass_from_dict`` to rebuild it from that shape.  ``tools.pipeline`` re-exports these
names."""
from __future__ import annotations

import json
import re

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from datasets.errors import ConfigError
from tools.vlp_presets import tracker_vlp_config

ESTIMATORS = ("fused", "vlp", "pdr", "smoothed")
DEFAULT_ESTIMATORS = ("fused", "vlp", "pdr")
MOTIONS = ("handheld", "handheld-imu", "cart")
FUSED_MODELS = ("pdr", "strapdown")
FUSED_VLP = ("unaided", "aided", "loop", "gated")  # what solves the `fused` filter's VLP windows (ReplayConfig.fused_vlp)


def _fusion_config_default():
    from fusion.config import FusionConfig

    return FusionConfig()


HANDHELD_MAX_TILT_ERROR_DEG = 20.0
# the handheld filter's error noise for its reported covariance (``covariance_analysis``): the fix
# noise the VLP reports plus a 0.05 m floor, fix biases of 0.1 m and 0.04 rad, 2 % step length,
# 0.02 rad step heading and 0.001 scale walk per sqrt(step), 0.03 rad fix-heading floor: measured
# on paper-walk seeds 1, 2 in session 6 (out/s6-fusedyaw; README's ``consistent.json``)
HANDHELD_ANALYSED_NOISE = (("fix_sigma_floor_m", 0.05), ("fix_bias_sigma_m", 0.1), ("sigma_length_rel", 0.02),
                           ("scale_walk_per_sqrt_step", 0.001), ("sigma_heading_step_rad", 0.02),
                           ("fix_heading_sigma_floor_rad", 0.03), ("fix_heading_bias_sigma_rad", 0.04))
HANDHELD_FIX_HEADING_SIGMA_FLOOR_RAD = 0.05  # session 9 (was 0.1): the joint VLP's fix headings
HANDHELD_STOP_RAMP_GAIN = 0.6  # PdrFilterConfig.stop_decel_gain / stop_accel_gain (0.5: a linear ramp)


def _pdr_filter_default():
    """The handheld `fused` filter: ``PdrFilterConfig`` plus the tilt check (a VLP fix whose
    pitch / roll disagree with the AHRS's gravity tilt by more than 20 deg is dropped: a wrong
    tilt comes with a wrong position).  Measured with the commands of README "The same on other
    walks" on paper-walk seeds 1, 2, 3 (calibrated paper room): fused horizontal p90 0.93 / 0.73 /
    0.64 m without the check, 0.60 / 0.65 / 0.62 m with it (20 deg came from the gating work on
    seeds 0-2; seed 3 was not used to choose it).

    Since session 3 also: the output passes through the state after each accepted fix
    (``fix_knots``, not only through the step states) and a fix's heading updates the heading
    offset (``fix_heading_sigma_floor_rad`` 0.1 rad).  Same commands, horizontal p90 m / yaw p90
    deg on seeds 1, 2 (chosen on these), 3 (held out): tilt check alone 0.597 / 5.13, 0.647 /
    5.04, 0.619 / 8.61; + fix_knots 0.476 / 5.11, 0.611 / 5.13, 0.572 / 8.61; + the heading
    update 0.477 / 4.28, 0.607 / 2.50, 0.599 / 10.21 (held-out seed 3: the heading update
    costs 1.6 deg of yaw p90 there).  These are with the VLP's floor warm start; without it
    (the tracker's default since) README "The same on other walks" has the figures.

    Since session 4 also the stop-aware motion model (``stop_model``: the position holds while
    the accelerometer is still, a deceleration leg into each stop and the first step after it
    from the stop's end, ramp gains 0.6), fixes applied at their own instant
    (``split_steps_at_fixes``), per-step length noise 5 %, scale walk 0.01 per sqrt(step), fix
    floor 0.4 m, and a heading-rate state (the AHRS's yaw drift, random walk 1e-4 rad/s per
    sqrt(s), initial sigma 0.002 rad/s); all chosen on seeds 1, 2 (the session's notes,
    out/s4-walk/SUMMARY.md, have the search).  Horizontal p90 m / yaw p90 deg (the session-3
    default in brackets): seeds 1, 2 (tune) 0.233 / 3.97 (0.476 / 4.59), 0.307 / 2.44 (0.422 /
    2.37); held out 3, 4, 5: 0.255 / 5.49 (0.484 / 5.92), 0.416 / 11.14 (0.580 / 12.17),
    0.502 / 3.70 (0.596 / 3.80).  ``smoother`` (RTS over the whole run; not the default: it is
    not causal) gives 0.165 / 0.196 / 0.196 / 0.353 / 0.392 m.

    Since session 5 also Gauss-Markov fix-bias states (``fix_bias_sigma_m`` 0.2 m and
    ``fix_heading_bias_sigma_rad`` 0.06 rad, correlation time 1 s each: the VLP fixes come in
    clusters at each stop whose mean errors are ~0.1-0.3 m and ~3-6 deg, so they are not white;
    out/s5-fusedwalk/SUMMARY.md), the heading-rate prior 0.005 rad/s (the mid-class gyro's turn-on
    bias, docs/simulator.md; the AHRS yaw drift is that bias) and the dpsi random walk 0.002 rad
    per sqrt(s) (was 0.01: the AHRS yaw error is drift + scale x turn to 0.05 deg rms, so the walk
    only has to carry the way the phone is held), and a state for the AHRS's yaw scale error
    (``heading_scale_sigma`` 0.01: the gyro scale factor, 0.5 % per axis for the mid class, makes
    the AHRS heading error jump by s x 170 deg at every on-the-spot turn).  Chosen on seeds 1, 2
    (grids in out/s5-fusedwalk); horizontal p90 m / yaw p90 deg, the session-4 default in
    brackets: seeds 1, 2 0.213 / 2.79 (0.233 / 3.97), 0.209 / 2.72 (0.307 / 2.44); held out 3, 4,
    5: 0.235 / 5.16 (0.255 / 5.49), 0.357 / 9.77 (0.416 / 11.14), 0.427 / 3.25 (0.502 / 3.70).
    The live tracker runs all but the scale state (``tools.live.pdr_state.LIVE_UNSUPPORTED``).

    Since session 7 the output's covariance is the covariance of this filter's error under the
    noise measured on seeds 1, 2 in session 6 (``HANDHELD_ANALYSED_NOISE``, the noise of
    README's ``consistent.json``; ``PdrFilterConfig.covariance_analysis``, ``fusion.pdr_analysis``)
    rather than the filter's own P, whose 0.4 m fix floor over-covers about 7x: the estimates do
    not change (the same TUM files), the horizontal NEES goes from 0.66 / 0.25 / 0.39 / 0.58 / 0.41
    to 3.10 / 1.00 / 1.75 / 2.42 / 1.96 on seeds 1-5 (README "The same on other walks").  The
    live tracker reports its own P (offline only, ``LIVE_UNSUPPORTED``).

    Session 9 (out/s9-lead/fsweep.py: a grid over the three fix-noise values on tune seeds 1, 2
    with the joint VLP of session 8, whose fixes are 2-3x better than the two-stage fixes these
    values were chosen for): the fix floor 0.4 -> 0.3 m, the fix-heading floor 0.1 -> 0.05 rad
    and the fix-heading bias 0.06 -> 0.03 rad, the one of the 18 that was better on both tune
    seeds in position and yaw with the lowest combined score (fused p90 m / yaw p90 deg, the
    previous values in brackets): seeds 1, 2 0.161 / 1.27 (0.164 / 1.42), 0.130 / 1.86 (0.135 /
    1.96); held out 3, 4, 5 0.152 / 2.14 (0.164 / 2.12), 0.149 / 1.96 (0.183 / 3.01), 0.185 /
    2.00 (0.212 / 2.12)."""
    import math

    from fusion.pdr_filter import PdrFilterConfig

    return PdrFilterConfig(max_tilt_error_rad=math.radians(HANDHELD_MAX_TILT_ERROR_DEG), fix_knots=True,
                           fix_heading_sigma_floor_rad=HANDHELD_FIX_HEADING_SIGMA_FLOOR_RAD,
                           stop_model=True, stop_decel_gain=HANDHELD_STOP_RAMP_GAIN,
                           stop_accel_gain=HANDHELD_STOP_RAMP_GAIN, split_steps_at_fixes=True,
                           sigma_length_rel=0.05, scale_walk_per_sqrt_step=0.01, fix_sigma_floor_m=0.3,
                           heading_rate_walk_rad_s_per_sqrt_s=1e-4, initial_sigma_heading_rate_rad_s=0.005,
                           heading_walk_rad_per_sqrt_s=0.002,
                           fix_bias_sigma_m=0.2, fix_bias_correlation_time_s=1.0,
                           fix_heading_bias_sigma_rad=0.03, fix_heading_bias_correlation_time_s=1.0,
                           heading_scale_sigma=0.01, covariance_analysis=dict(HANDHELD_ANALYSED_NOISE))


def _aided_default():
    from vlp.aided import AidedConfig

    return AidedConfig()


def _pdr_config_default():
    from pdr.config import PdrConfig

    return PdrConfig()


@dataclass(frozen=True)
class ReplayConfig:
    estimators: tuple[str, ...] = DEFAULT_ESTIMATORS
    vlp: Any = field(default_factory=tracker_vlp_config)
    fusion: Any = field(default_factory=_fusion_config_default)
    pdr: Any = field(default_factory=_pdr_config_default)
    fused_model: str = "pdr"  # what propagates `fused`: "pdr" steps or "strapdown" IMU (ESKF)
    pdr_filter: Any = field(default_factory=_pdr_filter_default)
    # "unaided" (default): the `vlp` estimator's fixes; "aided": the `fused` (PDR-propagated)
    # filter gets its VLP from ``vlp.aided`` in one loop (``run_aided_fused``; the `vlp`
    # estimator stays unaided); "loop": the same loop with the unaided solve (a second VLP
    # pass; equal to "unaided" since the tracker's VLP has no floor warm start); "gated": the
    # same loop with the (POI, LED) pair gate named by ``gate`` (``tools.gate_presets``: shadow
    # prediction, floor materials, specular lobes; ``run_gated_fused``)
    fused_vlp: str = "unaided"
    aided: Any = field(default_factory=_aided_default)
    gate: str = "tracker"  # the pair gate of fused_vlp "gated" (tools.gate_presets.GATES)

    def __post_init__(self) -> None:
        if self.fused_model not in FUSED_MODELS:
            raise ConfigKeyError(f"fused_model must be one of {', '.join(FUSED_MODELS)}, got {self.fused_model!r}",
                                 [("fused_model",)])
        if self.fused_vlp not in FUSED_VLP:
            raise ConfigKeyError(f"fused_vlp must be one of {', '.join(FUSED_VLP)}, got {self.fused_vlp!r}",
                                 [("fused_vlp",)])
        from tools.gate_presets import GATES

        if not isinstance(self.gate, str) or self.gate not in GATES:
            raise ConfigKeyError(f"gate must be one of {', '.join(GATES)}, got {self.gate!r}", [("gate",)])
        unknown = [name for name in self.estimators if name not in ESTIMATORS]
        if unknown or not self.estimators:
            raise ConfigKeyError(f"unknown estimator(s) {', '.join(unknown) or '(none given)'}; "
                                 f"choose from {', '.join(ESTIMATORS)}", [("estimators",)])

    @classmethod
    def preset(cls, motion: str = "handheld", estimators: tuple[str, ...] = DEFAULT_ESTIMATORS) -> "ReplayConfig":
        if motion not in MOTIONS:
            raise ConfigError(f"unknown motion preset {motion!r}; choose from {', '.join(MOTIONS)}")
        if motion == "cart":
            from tools.real_vlp_eval import cart_config

            return cls(estimators=estimators, fusion=cart_config(), fused_model="strapdown")
        if motion == "handheld-imu":
            from dataclasses import replace

            base = _fusion_config_default()
            fusion = replace(base, zero_velocity=replace(base.zero_velocity, enabled=True),
                             step_speed=replace(base.step_speed, enabled=True))
            return cls(estimators=estimators, fusion=fusion, fused_model="strapdown")
        return cls(estimators=estimators)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ReplayConfig":
        """The inverse of ``to_dict`` (e.g. the resolved configuration logged in an MCAP)."""
        from fusion.config import FusionConfig
        from fusion.pdr_filter import PdrFilterConfig
        from pdr.config import PdrConfig
        from vlp.aided import AidedConfig
        from vlp.config import VlpConfig

        parts = {"vlp": VlpConfig, "fusion": FusionConfig, "pdr": PdrConfig, "pdr_filter": PdrFilterConfig,
                 "aided": AidedConfig}
        unknown = sorted(set(data) - set(parts) - {"estimators", "fused_model", "fused_vlp", "gate"})
        if unknown:
            raise ConfigKeyError(f"replay configuration: unknown key(s) {', '.join(unknown)}",
                                 [(name,) for name in unknown])
        kwargs: dict[str, Any] = {k: dataclass_from_dict(c, data[k], k) for k, c in parts.items() if k in data}
        if "estimators" in data:
            names = data["estimators"]
            if not isinstance(names, list) or not all(isinstance(name, str) for name in names):
                raise ConfigKeyError(f"'estimators': a value of the wrong type or shape (expected a list of "
                                     f"estimator names, got {json.dumps(names)})", [("estimators",)])
            kwargs["estimators"] = tuple(names)
        if "fused_model" in data:
            kwargs["fused_model"] = data["fused_model"]
        if "fused_vlp" in data:
            kwargs["fused_vlp"] = data["fused_vlp"]
        if "gate" in data:  # (absent in logs before session 10: the default)
            kwargs["gate"] = data["gate"]
        return _construct(cls, kwargs, ())

    def to_dict(self) -> dict[str, Any]:
        return {
            "estimators": list(self.estimators),
            "vlp": _as_dict(self.vlp),
            "fusion": _as_dict(self.fusion),
            "pdr": _as_dict(self.pdr),
            "fused_model": self.fused_model,
            "pdr_filter": _as_dict(self.pdr_filter),
            "fused_vlp": self.fused_vlp,
            "aided": _as_dict(self.aided),
            "gate": self.gate,
        }


class ConfigKeyError(ConfigError):
    """A ConfigError about the values at some key paths of the configuration (``paths``: tuples
    of keys in the shape of ``ReplayConfig.to_dict``, the likeliest first), so that the reader of
    a configuration file can name the line (``config_line``; ``tools.cmd_replay.apply_config_file``).
    Its text is a ConfigError's: without a file or a line (a sweep grid point or a logged
    configuration has none)."""

    def __init__(self, message: str, paths: Any = ()):
        super().__init__(message)
        self.paths = tuple(tuple(path) for path in paths)


def dataclass_from_dict(cls: type, data: dict[str, Any], where: str = "") -> Any:
    """Rebuild a (nested) frozen config dataclass from its ``asdict`` form.

    Unknown keys are a ConfigError (a log written by another version says so rather than
    being silently half-applied); tuples come back as tuples.  A value not of its field's type
    (``_type_problem``: a bool for an int or float field, a float for an int field, text for a
    number, ...) is a ConfigError naming the dotted key (``where``: the path of ``data``):
    Python's comparisons would take ``true`` as 1 and 2.5 frames as a hop, and the dataclasses'
    range checks would pass them (`refrec replay --config`, `refrec sweep` grids, logged runs).
    Every ConfigError raised here is a ``ConfigKeyError`` carrying the key paths it is about.
    """
    import dataclasses
    import typing

    path = tuple(where.split(".")) if where else ()
    if not isinstance(data, dict):
        raise ConfigKeyError(f"{cls.__name__}: expected a mapping, got {type(data).__name__}", [path])
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigKeyError(f"{cls.__name__}: unknown key(s) {', '.join(unknown)}", [path + (k,) for k in unknown])
    values = {}
    for name, value in data.items():
        hint = hints.get(name)
        key = f"{where}.{name}" if where else name
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            value = dataclass_from_dict(hint, value, key)
        elif (problem := _type_problem(hint, value)) is not None:
            raise ConfigKeyError(f"'{key}': a value of the wrong type or shape ({problem}, got {json.dumps(value)})",
                                 [path + (name,)])
        elif isinstance(value, list) and typing.get_origin(hint) is tuple:
            value = tuple(value)
        values[name] = value
    return _construct(cls, values, path)


def _construct(cls: type, values: dict[str, Any], path: tuple) -> Any:
    """``cls(**values)``; its ConfigError (a range check) becomes a ConfigKeyError about the
    fields its text names (``_paths_named``: the field at fault is not otherwise known), else
    about ``path`` itself; a TypeError or ValueError (a value of a shape the dataclass's own
    code cannot take) becomes one too."""
    try:
        return cls(**values)
    except ConfigKeyError:
        raise
    except ConfigError as exc:
        named = _paths_named(cls, str(exc), path) or _culprits(cls, values, path)
        raise ConfigKeyError(str(exc), [*named, path]) from None
    except (TypeError, ValueError) as exc:
        named = _paths_named(cls, str(exc), path) or _culprits(cls, values, path)
        what = dotted(named[0] if named else path) or cls.__name__
        raise ConfigKeyError(f"'{what}': a value of the wrong type or shape ({exc})", [*named, path]) from None


def _culprits(cls: type, values: dict[str, Any], path: tuple) -> list[tuple]:
    """The fields of ``values`` whose default alone, in place of the given value, lets ``cls``
    be built: the field at fault of an error whose text names none (a TypeError of the
    dataclass's own code, "object of type 'float' has no len()")."""
    import dataclasses

    out = []
    for f in dataclasses.fields(cls):
        if f.name not in values:
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            continue
        try:
            cls(**{**values, f.name: default})
        except Exception:  # (still failing: not this field alone)
            continue
        out.append(path + (f.name,))
    return out


def _paths_named(cls: type, message: str, path: tuple) -> list[tuple]:
    """The key paths (``path`` + fields of ``cls``, into nested dataclasses) that the words of
    ``message`` name, in their order: "hop must be >= 1" names ``hop``,
    "FusionConfig.nonholonomic.lever_forward_m must ..." ``nonholonomic.lever_forward_m``.
    Quoted text (the values a message quotes) is skipped."""
    import dataclasses
    import typing

    out: list[tuple] = []
    for token in re.findall(r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*", re.sub(r"'[^']*'|\"[^\"]*\"", " ", message)):
        parts = token.split(".")
        for start in range(len(parts)):  # "FusionConfig.init.x" names x from InitConfig, init.x from FusionConfig
            node, found = cls, []
            for depth, part in enumerate(parts[start:]):
                if found and not dataclasses.is_dataclass(node):  # a mapping field's keys
                    found.extend(parts[start + depth:])  # ("covariance_analysis.fix_sigma_floor_m")
                    break
                fields = {f.name for f in dataclasses.fields(node)} if dataclasses.is_dataclass(node) else set()
                if part not in fields:
                    break
                found.append(part)
                node = typing.get_type_hints(node).get(part)
            if found:
                if path + tuple(found) not in out:
                    out.append(path + tuple(found))
                break
    return out


def config_line(paths: Any, lines: dict[tuple, int]) -> int | None:
    """The line (``lines``: ``tools.json_lines.json_key_lines`` of a configuration file) of the first of
    ``paths`` (a ``ConfigKeyError``'s) that the file names; else of the deepest enclosing object
    the file names (a check failing on values the file did not set, next to ones it did: the
    part of the file that made it fail); None when the file names none of them."""
    paths = tuple(path for path in paths if path)  # (the whole configuration: no one line)
    for path in paths:
        if path in lines:
            return lines[path]
    for path in paths:
        for depth in range(len(path) - 1, 0, -1):
            if path[:depth] in lines:
                return lines[path[:depth]]
    return None


def dotted(path: tuple) -> str:
    """``("pdr_filter", "x")`` -> ``pdr_filter.x``; ``("a", 2, "b")`` -> ``a[2].b``."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _type_problem(hint, value) -> str | None:
    """Why ``value`` is not of the plain type ``hint`` (bool, int, float, str, or a union of
    them with None; a nested config dataclass wants an object), else None; other hints (tuples,
    literals) are left to the dataclass's own checks."""
    import dataclasses
    import math
    import types
    import typing

    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        problems = [_type_problem(option, value) for option in options if option is not type(None)]
        return None if not problems or any(p is None for p in problems) else problems[0]
    if dataclasses.is_dataclass(hint):
        return None if isinstance(value, dict) else "expected an object"
    if hint is bool:
        return None if isinstance(value, bool) else "expected true or false"
    if hint is int:
        return None if isinstance(value, int) and not isinstance(value, bool) else "expected an integer"
    if hint is float:
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            return "expected a number"
        try:  # (json reads 1e400 as inf; a 400-digit integer does not fit a float)
            return None if math.isfinite(float(value)) else "expected a finite number"
        except OverflowError:
            return "expected a finite number"
    if hint is str:
        return None if isinstance(value, str) else "expected text"
    return None


def _as_dict(config: Any) -> dict[str, Any]:
    if hasattr(config, "to_dict"):
        return config.to_dict()
    return _jsonable(asdict(config))


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value
