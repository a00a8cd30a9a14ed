"""Where the keys of a JSON text are: their lines, for error messages that name the line
(``refrec replay|sweep|live --config``: ``tools.cmd_replay.read_json_object``)."""
from __future__ import annotations

import re
from dataclasses import dataclass, field

# what PyYAML's composer gets as a space in place (``json_key_lines``): all but YAML's printable
# characters, and its line breaks
_YAML_UNSAFE = re.compile("[^\x20-\x7e\xa0-\u2027\u202a-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def json_key_lines(text: str) -> "JsonLines | None":
    """Where the keys of a JSON text (one that ``json.loads`` reads, NaN aside) are: their
    1-based lines by key path, found by composing the text as YAML with PyYAML's pure-Python
    composer (JSON is YAML flow style, and YAML nodes carry their positions), or None where it
    cannot compose the text (a key longer than 1024 characters, PyYAML's limit for a key).

    The composer reads the text with every character YAML refuses or reads otherwise made a
    space (``_YAML_UNSAFE``: the same character offsets): tabs, CRs and newlines, which JSON has
    only between tokens (PyYAML refuses a tab there and a line break between a key and its
    ':'), and, which JSON has only inside strings, U+007F-U+009F, U+FFFE, U+FFFF (YAML refuses
    them raw) and U+0085, U+2028, U+2029 (YAML line breaks); a key holding one of the latter is
    then not found.  Lines are counted from the offsets as json counts them (newlines).
    ``\\/`` reads as in JSON; an escaped surrogate pair (emoji) is joined as json joins it
    (libyaml refuses it: not used)."""
    import yaml

    try:
        node = yaml.compose(_YAML_UNSAFE.sub(" ", text), Loader=yaml.SafeLoader)
    except (yaml.YAMLError, ValueError, UnicodeError):
        return None
    if node is None:
        return None
    found = JsonLines()

    def line(mark) -> int:
        return text.count("\n", 0, mark.index) + 1

    def walk(node, path: tuple) -> None:
        if isinstance(node, yaml.MappingNode):
            seen: dict[str, int] = {}
            for key_node, value_node in node.value:
                if not isinstance(key_node, yaml.ScalarNode) or key_node.style != '"':
                    continue  # (not a JSON key: cannot happen for a text json read)
                key = _as_json_reads(key_node.value)
                where = path + (key,)
                if key in seen:
                    found.duplicates.append((where, line(key_node.start_mark), seen[key]))
                seen[key] = line(key_node.start_mark)
                found.lines[where] = seen[key]  # the last one: the value json keeps
                walk(value_node, where)
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                found.lines[path + (i,)] = line(item.start_mark)
                walk(item, path + (i,))
        elif isinstance(node, yaml.ScalarNode) and not node.style:
            found.plain.append((node.value, line(node.start_mark)))

    found.lines[()] = line(node.start_mark)
    walk(node, ())
    return found


def _as_json_reads(text: str) -> str:
    """A YAML double-quoted scalar as json reads the same text: PyYAML leaves an escaped
    surrogate pair ("\\ud83d\\ude00") two surrogates, json joins them into one character."""
    try:
        return text.encode("utf-16", "surrogatepass").decode("utf-16")
    except UnicodeError:  # (a lone surrogate: json keeps it too)
        return text


@dataclass
class JsonLines:
    """``json_key_lines``: ``lines`` the line of each key path (a list item's by its index, the
    document's own at ``()``); ``duplicates`` (key path, line, line of the earlier one) for each
    key an object repeats, in document order; ``plain`` (text, line) of every unquoted value
    (numbers, true, false, null, and the NaN / Infinity json also reads), in document order."""

    lines: dict[tuple, int] = field(default_factory=dict)
    duplicates: list[tuple[tuple, int, int]] = field(default_factory=list)
    plain: list[tuple[str, int]] = field(default_factory=list)
