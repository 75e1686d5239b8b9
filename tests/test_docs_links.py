"""Every relative link in the project's Markdown resolves: the file exists and, for a Markdown
target, so does the anchor (an ``<a id>`` or a heading's GitHub slug).

The README and docs cross-link hundreds of measured paragraphs by anchor; a moved paragraph
or a renamed heading would otherwise leave a reader at the top of a 1,000-line page."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC_DIRS = ("docs", "benchmarks", "deploy", "examples")

_FENCE = re.compile(r"```.*?```", re.S)
_LINK = re.compile(r"\]\(([^)\s]+)\)")
_ANCHOR = re.compile(r'<a id="([^"]+)"')
_HEADING = re.compile(r"^#+ (.*)$", re.M)


def anchors(text: str) -> set[str]:
    """Explicit ``<a id>`` anchors and GitHub's heading slugs (lower case, punctuation but
    ``-`` and ``_`` dropped, spaces to ``-``)."""
    out = set(_ANCHOR.findall(text))
    for h in _HEADING.findall(_FENCE.sub("", text)):
        out.add(re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-"))
    return out


def broken_links(files: list[Path]) -> list[str]:
    """``file: link`` for every relative link whose file or anchor is missing."""
    bad: list[str] = []
    cache: dict[Path, set[str]] = {}
    for p in files:
        text = _FENCE.sub("", p.read_text(encoding="utf-8"))
        for m in _LINK.finditer(text):
            link = m.group(1)
            if re.match(r"[a-z]+:", link):  # http(s)://, mailto:
                continue
            path, _, frag = link.partition("#")
            target = (p.parent / path).resolve() if path else p.resolve()
            if not target.exists():
                bad.append(f"{p}: {link} (no such file)")
                continue
            if frag and target.suffix == ".md":
                if target not in cache:
                    cache[target] = anchors(target.read_text(encoding="utf-8"))
                if frag not in cache[target]:
                    bad.append(f"{p}: {link} (no such anchor)")
    return bad


def _markdown_files() -> list[Path]:
    files = [ROOT / "README.md"]
    for d in DOC_DIRS:
        files += sorted((ROOT / d).rglob("*.md"))
    return files


def test_every_relative_link_resolves() -> None:
    files = _markdown_files()
    assert len(files) > 5, files
    bad = broken_links(files)
    assert not bad, "broken links:\n" + "\n".join(bad)


def test_the_checker_finds_a_missing_file_and_a_missing_anchor(tmp_path: Path) -> None:
    (tmp_path / "b.md").write_text('# Real heading (s)\n<a id="kept"></a>\n')
    a = tmp_path / "a.md"
    a.write_text("[ok](b.md#real-heading-s) [ok](b.md#kept) [ok](#own)\n## Own\n"
                 "[gone](b.md#moved) [gone](c.md) [web](https://example.org/x#y)\n"
                 "```\n[in a code block](nowhere.md)\n```\n")
    bad = broken_links([a])
    assert len(bad) == 2, bad
    assert "b.md#moved (no such anchor)" in bad[0] and "c.md (no such file)" in bad[1]
