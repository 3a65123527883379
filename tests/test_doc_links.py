"""Every relative markdown link of the repository's pages resolves: the file (or folder)
exists, and a ``#anchor`` names a heading of the page it points to (GitHub's slugs)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = sorted(
    {
        REPO / "README.md",
        REPO / "configs" / "README.md",
        REPO / "data" / "README.md",
        *(REPO / "docs").glob("*.md"),
        *(REPO / "docs" / "results").glob("*.md"),
    }
)
# [text](target) and ![alt](target), not inside code; the target up to a space or ")"
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
INLINE_CODE = re.compile(r"`[^`\n]*`")


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, markup and punctuation dropped (hyphens
    and underscores kept), spaces to hyphens."""
    text = re.sub(r"[`*]|<[^>]+>", "", heading.strip()).lower()
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)  # a link keeps its text
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """Every heading's anchor of ``page`` (a repeated heading gets -1, -2, ...)."""
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", page.read_text(encoding="utf-8")).splitlines():
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        base = slug(m[1])
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def links(page: Path) -> list[str]:
    text = INLINE_CODE.sub("", FENCE.sub("", page.read_text(encoding="utf-8")))
    return [m[1] for m in LINK.finditer(text)]


def broken(page: Path, root: Path = REPO) -> list[str]:
    """What is wrong with each relative link of ``page`` (none: an empty list)."""
    found = []
    for target in links(page):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # https:, mailto:: not checked here
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page.resolve()
        if root.resolve() not in (dest, *dest.parents):
            found.append(f"{target}: outside the repository")
        elif not dest.exists():
            found.append(f"{target}: no such file")
        elif anchor and (dest.suffix != ".md" or anchor not in anchors(dest)):
            found.append(f"{target}: no heading #{anchor} in {dest.name}")
    return found


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(page: Path) -> None:
    assert not broken(page), broken(page)


def test_the_check_sees_a_missing_file_and_a_missing_heading(tmp_path: Path) -> None:
    (tmp_path / "other.md").write_text("# Other page\n\n## `bayesbrt sweep`: variants\n")
    page = tmp_path / "page.md"
    page.write_text(
        "[a](other.md#bayesbrt-sweep-variants) [b](missing.md) [c](other.md#nope) "
        "[d](#top) `[e](not-a-link.md)` [f](../elsewhere.md)\n\n# Top\n"
    )
    assert broken(page, root=tmp_path) == [
        "missing.md: no such file",
        "other.md#nope: no heading #nope in other.md",
        "../elsewhere.md: outside the repository",
    ]
