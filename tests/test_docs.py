"""The repository stands alone: its text points only at files and sections it contains.

- No tracked text file refers to the hand-over documents outside the repository (the old
  design and papers notes in a sibling ``shared`` folder).
- Every relative Markdown link resolves to a tracked-tree file (and its ``#anchor``, if
  any, to a heading there); every ``docs/<file>.md`` mention names an existing file.
- Every citation ``docs/<file>.md, "Heading"`` names a heading of that file (the citation
  form of docs/design.md and docs/papers.md).
"""

from __future__ import annotations

import re
import subprocess
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: references to the documents outside the repository (built so this file does not match)
_OUTSIDE = re.compile(
    "|".join(
        (
            re.escape(".." + "/shared"),
            re.escape("shared/" + "DESIGN" + ".md"),
            re.escape("shared/" + "PAPERS" + ".md"),
            r"\b" + "DESIGN" + r"\.md\b",
            r"\b" + "PAPERS" + r"\.md\b",
        )
    )
)
_MD_LINK = re.compile(r"!?\[[^\]\n]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
_DOCS_MENTION = re.compile(r"(?<![\w./-])docs/([\w.-]+\.md)\b")
#: ``docs/<file>.md, "Heading"``; the heading may follow on the next line of a comment
_CITATION = re.compile(r'(?<![\w./-])docs/([\w.-]+\.md),\s*(?:#\s*)?"([^"\n]+)"')
_HEADING = re.compile(r"^#{1,6}\s+(.+?)\s*#*\s*$")
_FENCE = re.compile(r"^\s*(```|~~~)")


@cache
def tracked_text_files() -> tuple[Path, ...]:
    """Tracked files present in the work tree that read as UTF-8 text."""
    out = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout
    files = []
    for name in out.decode().split("\0"):
        path = ROOT / name
        if not name or not path.is_file():  # deleted in the work tree
            continue
        data = path.read_bytes()
        if b"\0" in data:
            continue
        try:
            data.decode("utf-8")
        except UnicodeDecodeError:
            continue
        files.append(path)
    return tuple(files)


def _text(path: Path) -> str:
    return path.read_text(encoding="utf-8")


def _outside_fences(text: str) -> list[tuple[int, str]]:
    """(line number, line) of a Markdown text, fenced code blocks left out."""
    lines, fenced = [], False
    for i, line in enumerate(text.splitlines(), 1):
        if _FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            lines.append((i, line))
    return lines


@cache
def headings(path: Path) -> frozenset[str]:
    """The heading texts of a Markdown file (any level, code blocks excluded)."""
    found = set()
    for _, line in _outside_fences(_text(path)):
        m = _HEADING.match(line)
        if m:
            found.add(m.group(1).strip())
    return frozenset(found)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to dashes."""
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return s.replace(" ", "-")


def _where(path: Path, text: str, pos: int) -> str:
    return f"{path.relative_to(ROOT)}:{text.count(chr(10), 0, pos) + 1}"


def outside_references(files) -> list[str]:
    bad = []
    for path in files:
        text = _text(path)
        bad += [f"{_where(path, text, m.start())}: {m.group(0)}" for m in _OUTSIDE.finditer(text)]
    return bad


def broken_links(files) -> list[str]:
    """Relative Markdown links whose file (or #anchor) does not exist."""
    bad = []
    for path in files:
        if path.suffix != ".md":
            continue
        for lineno, line in _outside_fences(_text(path)):
            for m in _MD_LINK.finditer(line):
                target = m.group(1)
                if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, mailto:, ...
                    continue
                file_part, _, anchor = target.partition("#")
                dest = (path.parent / file_part).resolve() if file_part else path
                where = f"{path.relative_to(ROOT)}:{lineno}: ({target})"
                if not dest.exists():
                    bad.append(f"{where}: no such file")
                elif (
                    anchor
                    and dest.suffix == ".md"
                    and anchor not in {slug(h) for h in headings(dest)}
                ):
                    bad.append(f"{where}: no heading with anchor #{anchor}")
    return bad


def missing_docs(files) -> list[str]:
    """``docs/<file>.md`` mentions whose file does not exist."""
    bad = []
    for path in files:
        text = _text(path)
        for m in _DOCS_MENTION.finditer(text):
            if not (ROOT / "docs" / m.group(1)).is_file():
                bad.append(f"{_where(path, text, m.start())}: docs/{m.group(1)}")
    return bad


def broken_citations(files) -> list[str]:
    """``docs/<file>.md, "Heading"`` citations naming no heading of that file."""
    bad = []
    for path in files:
        text = _text(path)
        for m in _CITATION.finditer(text):
            doc = ROOT / "docs" / m.group(1)
            if doc.is_file() and m.group(2) not in headings(doc):
                bad.append(f'{_where(path, text, m.start())}: docs/{m.group(1)}, "{m.group(2)}"')
    return bad


def test_there_are_files_to_check():
    names = {p.relative_to(ROOT).as_posix() for p in tracked_text_files()}
    assert {"README.md", "docs/design.md", "docs/papers.md"} <= names


def test_nothing_points_outside_the_repository():
    bad = outside_references(tracked_text_files())
    assert not bad, "references to documents outside the repository:\n" + "\n".join(bad)


def test_relative_markdown_links_resolve():
    bad = broken_links(tracked_text_files())
    assert not bad, "broken Markdown links:\n" + "\n".join(bad)


def test_docs_mentions_name_existing_files():
    bad = missing_docs(tracked_text_files())
    assert not bad, "docs/<file>.md mentions without the file:\n" + "\n".join(bad)


def test_section_citations_name_existing_headings():
    bad = broken_citations(tracked_text_files())
    assert not bad, "citations of headings that do not exist:\n" + "\n".join(bad)


def test_the_design_has_its_sections():
    want = {
        "Layout and layering",
        "Protocol",
        "One control cycle",
        "Missed or late data",
        "Clocks",
        "Determinism",
        "Emulator",
        "Logging",
        "Threat model",
    }
    assert want <= headings(ROOT / "docs" / "design.md")


@pytest.mark.parametrize(
    ("text", "kind"),
    [
        ("see ../" + "shared/notes", "outside"),
        ("as in " + "DESIGN" + ".md", "outside"),
        ("docs/" + 'design.md, "No such heading"', "citation"),
        ("docs/" + "no_such_page.md", "mention"),
    ],
)
def test_the_checks_catch_a_broken_pointer(tmp_path, monkeypatch, text, kind):
    """Each check flags one bad pointer (so a passing run means something)."""
    probe = tmp_path / "probe.md"
    probe.write_text(f"{text}\n[x](no_such_file.md)\n", encoding="utf-8")
    monkeypatch.setattr("tests.test_docs._where", lambda path, text, pos: f"{path.name}:{pos}")
    checks = {
        "outside": outside_references,
        "citation": broken_citations,
        "mention": missing_docs,
    }
    assert checks[kind]([probe])
    monkeypatch.setattr("tests.test_docs.ROOT", tmp_path)
    assert broken_links([probe])
