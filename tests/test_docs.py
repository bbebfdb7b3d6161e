"""Every relative link in README.md and docs/*.md names a file that exists and, with ``#anchor``, a
heading of that file (as GitHub makes anchors of headings). A heading renamed once broke three links
to results.md with no test noticing."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped but for - and _, spaces to -."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """The anchors of ``page``'s headings (outside code blocks); a repeated one gets -1, -2, ..."""
    out: set[str] = set()
    seen: dict[str, int] = {}
    for match in re.finditer(r"^#{1,6} (.+)$", FENCE.sub("", page.read_text()), re.M):
        base = slug(match.group(1))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def links(page: Path) -> list[str]:
    return [t for t in re.findall(r"\]\(([^)\s]+)\)", FENCE.sub("", page.read_text())) if not re.match(r"\w+:", t)]


def test_the_anchor_rule_is_githubs():
    assert (
        slug("Time to solve FetchPickAndPlace (issue 33; in progress)")
        == "time-to-solve-fetchpickandplace-issue-33-in-progress"
    )
    assert slug("Multi-step targets (`--n-step`, off by default)") == "multi-step-targets---n-step-off-by-default"
    assert "per-epoch-where-the-time-goes" in anchors(ROOT / "docs" / "performance.md")


def test_there_are_links_to_check():
    assert sum(len(links(p)) for p in PAGES) > 50


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_each_relative_link_names_a_file_and_heading_that_exist(page):
    broken = []
    for target in links(page):
        file, _, anchor = target.partition("#")
        dest = (page.parent / file) if file else page
        if not dest.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target} (no such heading)")
    assert not broken, f"{page.name}: {', '.join(broken)}"
