"""YAML reading with line numbers, so every complaint can name the line (RECORDING.md rules)."""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from datasets.csvio import read_text
from datasets.errors import RecordingError


class LineDict(dict):
    """A mapping that remembers the 1-based line of each key (``lines[key]``) and its own."""

    lines: dict[str, int]
    line: int


class LineList(list):
    line: int


class _LineLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # libyaml when present: same nodes, 5x faster
    """SafeLoader whose mappings and sequences remember their lines (constructors below)."""


def _construct_mapping(loader: _LineLoader, node: yaml.MappingNode) -> LineDict:
    loader.flatten_mapping(node)
    out = LineDict()
    out.lines = {}
    out.line = node.start_mark.line + 1
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError:  # ("{[a, b]: c}": a list or mapping as a key was a TypeError traceback)
            line = key_node.start_mark.line + 1
            raise RecordingError(loader.name, "a list or mapping cannot be a key", line) from None
        if key in out:
            raise RecordingError(loader.name, f"duplicate key '{key}'", key_node.start_mark.line + 1)
        out[key] = loader.construct_object(value_node, deep=True)
        out.lines[key] = key_node.start_mark.line + 1
    return out


def _construct_sequence(loader: _LineLoader, node: yaml.SequenceNode) -> LineList:
    out = LineList(loader.construct_object(child, deep=True) for child in node.value)
    out.line = node.start_mark.line + 1
    return out


# YAML 1.2 floats: PyYAML (YAML 1.1) reads "1e-4" (no dot) as text; other writers emit it.
_LineLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _construct_timestamp(loader: _LineLoader, node: yaml.ScalarNode):
    """YAML 1.1 dates ("2024-02-30" resolves as one): an impossible date was datetime's
    ValueError, a traceback; now one error on its line (a valid date is then a wrong type)."""
    try:
        return yaml.constructor.SafeConstructor.construct_yaml_timestamp(loader, node)
    except (ValueError, OverflowError) as err:
        line = node.start_mark.line + 1
        raise RecordingError(loader.name, f"{node.value!r} is not a valid date ({err})", line) from None


_LineLoader.add_constructor("tag:yaml.org,2002:timestamp", _construct_timestamp)
_LineLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_LineLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG, _construct_sequence)


def load_yaml(path: Path) -> LineDict:
    """Load a YAML mapping; any syntax problem becomes one RecordingError with its line."""
    text = read_text(path)
    try:
        loader = _LineLoader(text)
        loader.name = str(path)
        try:
            data = loader.get_single_data()
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as err:
        line = err.problem_mark.line + 1 if err.problem_mark else None
        problem = f"YAML syntax: {err.problem}"
        if err.context and err.context_mark is not None and err.context_mark.line + 1 != line:
            problem += f" ({err.context} that starts on line {err.context_mark.line + 1})"  # e.g. an unclosed '['
        raise RecordingError(path, problem, line) from None
    if not isinstance(data, LineDict):
        raise RecordingError(path, "expected a YAML mapping at the top level", 1)
    return data


class Fields:
    """Typed access to one YAML mapping, with file/line in every error and unknown-key warnings."""

    def __init__(self, path: Path, data: Any, where: str, warnings: list[str], line: int | None = None):
        self.path = path
        self.where = where  # e.g. "leds[2]" for messages
        self.warnings = warnings
        if not isinstance(data, dict):
            raise RecordingError(path, f"{where or 'document'}: expected a mapping", line)
        self.data = data
        self.line = getattr(data, "line", line)
        self.used: set[str] = set()

    def _line(self, key: str) -> int | None:
        return getattr(self.data, "lines", {}).get(key, self.line)

    def _name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def error(self, key: str, problem: str) -> RecordingError:
        return RecordingError(self.path, f"'{self._name(key)}': {problem}", self._line(key))

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = ..., required: bool = True) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is not ...:
                return default
            raise RecordingError(self.path, f"missing required key '{self._name(key)}'", self.line)
        return self.data[key]

    def number(self, key: str, default: Any = ..., *, positive: bool = False, nonneg: bool = False) -> float:
        value = self.raw(key, default)
        if value is None and default is not ...:  # (an optional key given as null: absent, its default)
            return default
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"expected a number, got {value!r}")
        value = _as_float(value)
        if value is None:
            raise self.error(key, "number beyond the floating-point range")
        if not np.isfinite(value):
            raise self.error(key, f"non-finite number {value!r}")
        if positive and value <= 0:
            raise self.error(key, f"must be > 0, got {value!r}")
        if nonneg and value < 0:
            raise self.error(key, f"must be >= 0, got {value!r}")
        return value

    def integer(self, key: str, default: Any = ...) -> int:
        value = self.raw(key, default)
        if value is None and default is not ...:  # (null: absent)
            return default
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected an integer, got {value!r}")
        return int(value)

    def string(self, key: str, default: Any = ..., choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(key, default)
        if value is None and default is not ...:  # (null: absent)
            return default
        if not isinstance(value, str):
            raise self.error(key, f"expected text, got {value!r}")
        if choices is not None and value not in choices:
            raise self.error(key, f"expected one of {', '.join(choices)}, got {value!r}")
        return value

    def vector(self, key: str, length: int | tuple[int, ...] | None = None, default: Any = ...) -> np.ndarray:
        value = self.raw(key, default)
        if value is None and default is not ...:  # (null: absent)
            return default
        return as_vector(self.path, value, self._name(key), self._line(key), length)

    def mapping(self, key: str, default: Any = ...) -> "Fields | None":
        value = self.raw(key, default)
        if value is None:
            return None
        return Fields(self.path, value, self._name(key), self.warnings, self._line(key))

    def warn_unknown(self, known: tuple[str, ...] = ()) -> None:
        for key in self.data:
            if key not in self.used and key not in known:
                line = self._line(key)
                self.warnings.append(f"{self.path}:{line}: unknown key '{self._name(key)}' (ignored)")

    def unknown(self) -> dict[str, Any]:
        return {k: v for k, v in self.data.items() if k not in self.used}


def _as_float(value: int | float) -> float | None:
    """``float(value)``, or None for an integer beyond the double range ("rate_hz: 1" followed by
    400 zeros was an OverflowError traceback; a float literal that large already reads as inf)."""
    try:
        return float(value)
    except OverflowError:
        return None


def as_vector(path: Path, value: Any, name: str, line: int | None, length: int | tuple[int, ...] | None) -> np.ndarray:
    if not isinstance(value, (list, tuple)):
        raise RecordingError(path, f"'{name}': expected a list of numbers, got {value!r}", line)
    out = []
    for item in value:
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            raise RecordingError(path, f"'{name}': expected numbers, got {item!r}", line)
        number = _as_float(item)
        if number is None:
            raise RecordingError(path, f"'{name}': number beyond the floating-point range", line)
        if not np.isfinite(number):
            raise RecordingError(path, f"'{name}': non-finite number {item!r}", line)
        out.append(number)
    lengths = (length,) if isinstance(length, int) else length
    if lengths is not None and len(out) not in lengths:
        want = " or ".join(str(n) for n in lengths)
        raise RecordingError(path, f"'{name}': expected {want} numbers, got {len(out)}", line)
    return np.array(out, dtype=float)


def flow_list(values: Any, fmt: str = "{!r}") -> str:
    """Render a short list in YAML flow style with exact (repr) floats."""
    items = []
    for v in values:
        if isinstance(v, (list, tuple, np.ndarray)):
            items.append(flow_list(v, fmt))
        elif isinstance(v, (float, np.floating)):
            items.append(yaml_float(v))
        elif isinstance(v, (int, np.integer)):
            items.append(str(int(v)))
        else:
            items.append(yaml.safe_dump(v, default_flow_style=True).strip().removesuffix("...").strip())
    return "[" + ", ".join(items) + "]"


def yaml_float(value: float) -> str:
    """Exact float text that every YAML reader takes as a number (1.1 needs a dot: 2.0e-05)."""
    text = repr(float(value))
    if "e" in text and "." not in text.split("e")[0]:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def yaml_number(value: float) -> str:
    """``yaml_float``, but a whole number as an integer ("50", not "50.0")."""
    return str(int(value)) if float(value).is_integer() else yaml_float(value)
