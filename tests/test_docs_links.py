"""Every Markdown link in README.md and docs/*.md resolves: its file exists and its anchor is a heading.

A link is ``[text](#anchor)``, ``[text](file)`` or ``[text](file#anchor)``, relative to the file
that holds it; web links (``http:``, ``https:``, ``mailto:``) are not followed.  Anchors are
GitHub's heading slugs: the heading's text (inline code kept, link targets and HTML tags dropped),
lowercased, every character other than a letter, digit, space, '-' or '_' removed, each space
turned into '-'; a repeated slug gets '-1', '-2', ... in order.  Headings and links inside fenced
code blocks or inline code do not count.
"""
from __future__ import annotations

import re
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_FENCE = re.compile(r"^\s{0,3}(```|~~~)")
_HEADING = re.compile(r"^\s{0,3}(#{1,6})\s+(.*?)(?:\s+#+)?\s*$")
_LINK = re.compile(r"\[((?:[^\[\]]|\[[^\[\]]*\])*)\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_CODE_SPAN = re.compile(r"(`+)((?:(?!\n[ \t]*\n).)+?)(?<!`)\1(?!`)", re.DOTALL)
_HTML_ANCHOR = re.compile(r"<a\s+(?:name|id)=\"([^\"]+)\"", re.IGNORECASE)
_EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)


def markdown_files(root: Path) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def slug(heading: str) -> str:
    """GitHub's anchor for a heading's text."""
    text = _LINK.sub(lambda m: m.group(1), heading)
    text = re.sub(r"<[^>]+>", "", text)
    text = text.strip().lower()
    text = "".join(ch for ch in text if ch.isalnum() or ch in " -_")
    return text.replace(" ", "-")


def _prose_lines(text: str):
    """(line number, line) outside fenced code blocks."""
    fenced = False
    for number, line in enumerate(text.splitlines(), start=1):
        if _FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            yield number, line


def anchors(path: Path) -> set[str]:
    """Every anchor a link into ``path`` may name."""
    found: set[str] = set()
    seen: dict[str, int] = {}
    for _, line in _prose_lines(path.read_text(encoding="utf-8")):
        found.update(_HTML_ANCHOR.findall(line))
        match = _HEADING.match(line)
        if not match:
            continue
        base = slug(match.group(2))
        count = seen.get(base, 0)
        seen[base] = count + 1
        found.add(base if count == 0 else f"{base}-{count}")
    return found


def links(path: Path):
    """(line number, target) of every Markdown link outside code; a link's text may wrap lines."""
    source = path.read_text(encoding="utf-8").splitlines()
    prose = [""] * len(source)
    for number, line in _prose_lines("\n".join(source)):
        prose[number - 1] = line
    text = "\n".join(prose)
    spans = [m.span() for m in _CODE_SPAN.finditer(text)]
    for match in _LINK.finditer(text):
        start = match.start()
        # a link whose opening bracket sits inside inline code is code, not a link
        if any(a <= start < b for a, b in spans):
            continue
        yield text.count("\n", 0, match.start(2)) + 1, match.group(2)


def broken_links(root: Path) -> tuple[list[str], int]:
    """('file:line: problem' for each link that does not resolve, number of links checked)."""
    problems: list[str] = []
    checked = 0
    cache: dict[Path, set[str]] = {}
    for path in markdown_files(root):
        where = path.relative_to(root)
        for number, target in links(path):
            if _EXTERNAL.match(target):
                continue
            checked += 1
            file_part, _, anchor = target.partition("#")
            dest = (path.parent / file_part).resolve() if file_part else path
            if not dest.exists():
                problems.append(f"{where}:{number}: {target}: no file {file_part}")
                continue
            if not anchor:
                continue
            if dest.suffix != ".md":
                problems.append(f"{where}:{number}: {target}: an anchor into a file that is not Markdown")
                continue
            if dest not in cache:
                cache[dest] = anchors(dest)
            if anchor not in cache[dest]:
                problems.append(f"{where}:{number}: {target}: no heading with anchor #{anchor}")
    return problems, checked


def test_slugs_follow_githubs_rule():
    assert slug("Live tracking (`refrec live`, `python -m tools.live.soak`)") == \
        "live-tracking-refrec-live-python--m-toolslivesoak"
    assert slug("Where it stands (the issues' targets)") == "where-it-stands-the-issues-targets"
    assert slug("Set-up: two commands on a fresh machine") == "set-up-two-commands-on-a-fresh-machine"
    assert slug("Session 12: IMU holes (`TrackerConfig.max_imu_bridge_s`, `refrec live --max-imu-bridge S`)") \
        == "session-12-imu-holes-trackerconfigmax_imu_bridge_s-refrec-live---max-imu-bridge-s"
    assert slug("A [linked](other.md#x) *word*") == "a-linked-word"


def test_repeated_headings_and_code_blocks(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "README.md").write_text(
        "# Top\n\n## Part\n\n## Part\n\n```\n# not a heading\n[x](#nowhere)\n```\n\n"
        "`[y](#nowhere)` and [z](#part-1) and [w](#part-2) and [v](docs/a.md#not-a-heading)\n"
        "and a [wrapped\nlink](#wrapped-nowhere)\n")
    (tmp_path / "docs" / "a.md").write_text("# A\n\n[back](../README.md#top)\n")
    assert anchors(tmp_path / "README.md") == {"top", "part", "part-1"}
    problems, checked = broken_links(tmp_path)
    assert checked == 5
    assert problems == [
        "README.md:12: #part-2: no heading with anchor #part-2",
        "README.md:12: docs/a.md#not-a-heading: no heading with anchor #not-a-heading",
        "README.md:14: #wrapped-nowhere: no heading with anchor #wrapped-nowhere",
    ]


def test_every_link_in_readme_and_docs_resolves():
    problems, checked = broken_links(ROOT)
    assert problems == []
    # the README's contents line and issue table alone link more than 30 anchors
    assert checked >= 40


def test_a_broken_anchor_or_file_in_a_copy_is_reported(tmp_path):
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    assert broken_links(tmp_path)[0] == []
    readme = tmp_path / "README.md"
    text = readme.read_text(encoding="utf-8")
    assert "(docs/limits.md#known-limits)" in text
    readme.write_text(text.replace("(docs/limits.md#known-limits)", "(docs/limits.md#known-limit)", 1),
                      encoding="utf-8")
    (tmp_path / "docs" / "speed.md").unlink()
    problems, _ = broken_links(tmp_path)
    assert any(p.startswith("README.md:") and p.endswith("no heading with anchor #known-limit")
               for p in problems)
    assert any("no file docs/speed.md" in p for p in problems)
    assert all("#known-limit" in p or "speed.md" in p for p in problems)
