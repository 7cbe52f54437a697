"""Every page a reader opens points at what exists: each relative link in the README, docs/, the
changelog and every curated README names a file or folder of the repository, and a link into a
Markdown page's section names one of its headings (GitHub's anchors)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINK = re.compile(r"\]\(([^)\s]+)\)")
FENCE = re.compile(r"^(```|~~~)")


def pages() -> list[Path]:
    """The Markdown pages the repository keeps (git's list: what a clone has)."""
    out = subprocess.run(["git", "ls-files", "*.md"], cwd=ROOT, capture_output=True, text=True, check=True)
    return [ROOT / line for line in out.stdout.split()]


def anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation but '-' and '_' dropped, spaces to '-'."""
    text = re.sub(r"[`*]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    found, fenced = set(), False
    for line in page.read_text().splitlines():
        if FENCE.match(line):
            fenced = not fenced
        elif not fenced and line.startswith("#"):
            found.add(anchor(line.lstrip("#")))
    return found


def links(page: Path) -> list[str]:
    """The relative links of a page, outside code blocks and code spans."""
    found, fenced = [], False
    for line in page.read_text().splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            found += [t for t in LINK.findall(re.sub(r"`[^`]*`", "", line)) if not re.match(r"[a-z]+:", t)]
    return found


def broken(page: Path, root: Path = ROOT) -> list[str]:
    """The links of a page that name nothing under `root`, each with why."""
    bad = []
    for target in links(page):
        path, _, section = target.partition("#")
        where = (page.parent / path).resolve() if path else page
        if root not in where.parents and where != root:
            bad.append(f"{target} (outside the repository)")
        elif not where.exists():
            bad.append(f"{target} (no such file)")
        elif section and where.suffix == ".md" and section not in anchors(where):
            bad.append(f"{target} (no heading '{section}' in {where.name})")
    return bad


@pytest.mark.parametrize("page", pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_names_something_that_exists(page):
    """Catches: a link to a renamed or removed page, curated folder or file, and a link to a
    section whose heading was reworded."""
    assert broken(page) == []


def test_a_broken_link_and_a_missing_section_are_found(tmp_path):
    """Catches: a checker that passes everything, reads links inside code, or misses a link that
    leaves the repository (the pages are planted here)."""
    (tmp_path / "repo").mkdir()
    (tmp_path / "outside.md").write_text("# Out\n")
    (tmp_path / "repo" / "other.md").write_text("# A heading, with `code`\n")
    page = tmp_path / "repo" / "page.md"
    page.write_text(
        "[ok](other.md#a-heading-with-code) [gone](missing.md) [section](other.md#nowhere)\n"
        "```\n[in code](nothing.md)\n```\n`[span](nothing.md)` [web](https://example.org) [up](../outside.md)\n"
    )
    assert broken(page, tmp_path / "repo") == [
        "missing.md (no such file)",
        "other.md#nowhere (no heading 'nowhere' in other.md)",
        "../outside.md (outside the repository)",
    ]
