"""``tools.logs.schemas.schema_bytes``: the registered schema data are the bytes of
``json.dumps(schema, indent=2)`` (Foxglove's: ``ensure_ascii=False`` plus a newline, the layout
of its schema files) whichever encoder wrote them (orjson's indenting writer where it can, issue
6 speed)."""
from __future__ import annotations

import json

from tools.logs.schemas import _indented, builders, schema, schema_bytes


def test_every_schema_has_the_json_module_bytes():
    names = list(builders())
    assert len(names) >= 18
    for name in names:
        if name.startswith("foxglove."):
            expected = (json.dumps(schema(name), indent=2, ensure_ascii=False) + "\n").encode("utf-8")
        else:
            expected = json.dumps(schema(name), indent=2).encode("utf-8")
        assert schema_bytes(name) == expected, name


def test_indented_falls_back_where_orjson_would_differ():
    value = {"title": "Winkel \u00b0", "minimum": 1e-05, "items": [{"a": [1, True, None]}, {}], "empty": []}
    for ascii_only in (True, False):
        assert _indented(value, ascii_only=ascii_only) == json.dumps(value, indent=2, ensure_ascii=ascii_only).encode("utf-8")
    no_float = {"title": "Winkel \u00b0", "items": [{"a": [1, True, None]}, {}], "empty": []}
    for ascii_only in (True, False):
        assert _indented(no_float, ascii_only=ascii_only) == json.dumps(no_float, indent=2, ensure_ascii=ascii_only).encode("utf-8")
    assert _indented({1: "a"}, ascii_only=True) == json.dumps({1: "a"}, indent=2).encode("utf-8")  # orjson refuses int keys
