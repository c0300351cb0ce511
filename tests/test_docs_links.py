"""Every relative link of README.md, BENCHMARKS.md and docs/ resolves: the file exists and, for a `#anchor` into a
Markdown page, that page has a heading of that anchor (GitHub's rule: lower case, punctuation dropped, spaces to
hyphens). Fast: it reads text only."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "BENCHMARKS.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def slug(heading: str) -> str:
    """A heading's anchor as GitHub makes it."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text())
    seen: dict[str, int] = {}
    out = set()
    for m in re.finditer(r"^#{1,6} (.+)$", text, re.M):
        s = slug(m.group(1))
        n = seen.get(s, 0)
        out.add(s if n == 0 else f"{s}-{n}")  # GitHub numbers a repeated heading's anchor
        seen[s] = n + 1
    return out


def links(page: Path) -> list[str]:
    text = FENCE.sub("", page.read_text())
    text = re.sub(r"`[^`\n]*`", "", text)  # code spans are not links
    return [m.group(1) for m in LINK.finditer(text)]


def test_slug_follows_github():
    """The anchor rule on headings of this repository's kinds."""
    assert slug("The UR5 (`--arm ur5`)") == "the-ur5---arm-ur5"
    assert slug("Fig. 11: fixed vs dynamic dt2") == "fig-11-fixed-vs-dynamic-dt2"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page):
    """Each link that is not a web address names a file of the repository, and its anchor a heading there."""
    bad = []
    for target in links(page):
        if re.match(r"[a-z]+:", target):  # https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{target}: no heading #{anchor} in {dest.relative_to(ROOT)}")
    assert not bad, f"{page.relative_to(ROOT)}: " + "; ".join(bad)


def test_readme_names_no_issue_number():
    """The README stands alone: nothing in it points at an issue tracker's numbers."""
    found = re.findall(r"\bissues? #?\d+", (ROOT / "README.md").read_text(), re.I)
    assert not found, found
