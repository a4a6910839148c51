"""Every relative markdown link in README.md and docs/ points at a file that exists, and every
``#anchor`` at a heading of that file (GitHub's heading slugs)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]

_FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)
_CODE = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
_HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$", re.M)


def _prose(text: str) -> str:
    """The text without fenced code blocks and inline code spans."""
    return _CODE.sub("", _FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.replace("`", "").lower()).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """The anchors of a markdown file's headings, repeated ones numbered as GitHub does."""
    seen: dict[str, int] = {}
    out = set()
    for h in _HEADING.findall(_FENCE.sub("", path.read_text())):
        s = slug(h)
        n = seen.get(s, 0)
        out.add(s if n == 0 else f"{s}-{n}")
        seen[s] = n + 1
    return out


def links(path: Path) -> list[str]:
    """The relative link targets of a markdown file (no scheme, no mailto)."""
    return [t for t in _LINK.findall(_prose(path.read_text()))
            if not re.match(r"^[a-z][a-z0-9+.-]*:", t)]


def test_slug_follows_github():
    assert slug("2026-12-18 — the q = 3 default over 5 h") == (
        "2026-12-18--the-q--3-default-over-5-h")
    assert slug("Importing a logger's file (`chainwatch import`)") == (
        "importing-a-loggers-file-chainwatch-import")


def test_the_pages_are_found():
    assert (REPO / "README.md") in PAGES and len(PAGES) >= 5


def broken(page: Path) -> list[str]:
    """The links of ``page`` whose file or heading does not exist."""
    bad = []
    for target in links(page):
        file, _, frag = target.partition("#")
        dest = (page.parent / file).resolve() if file else page
        if not dest.exists():
            bad.append(f"{target}: no file {dest}")
        elif frag and dest.suffix == ".md" and frag not in anchors(dest):
            bad.append(f"{target}: no heading #{frag} in {dest.name}")
    return bad


def test_a_broken_link_is_found(tmp_path):
    (tmp_path / "b.md").write_text("# The B page\n")
    page = tmp_path / "a.md"
    page.write_text("# A\n[ok](b.md#the-b-page) [self](#a) [web](https://x.org/y.md) `[no](c.md)`\n"
                    "[gone](c.md) [no heading](b.md#other)\n```\n[in code](d.md)\n```\n")
    assert broken(page) == [f"c.md: no file {tmp_path / 'c.md'}",
                            "b.md#other: no heading #other in b.md"]


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_relative_links_resolve(page):
    bad = broken(page)
    assert not bad, f"{page.relative_to(REPO)}: " + "; ".join(bad)
