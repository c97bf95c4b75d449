"""The model's documentation lives in the project: docs/physics.md, cited by anchor.

Every text file of the project is scanned (git's tracked and not-ignored files; this file, which
plants mistakes to test the scan, is left out): none may cite the specification file that is not
shipped, and every ``physics.md#anchor`` must name a heading of docs/physics.md, by GitHub's rule
for turning headings into anchors.
"""
from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PHYSICS = ROOT / "docs" / "physics.md"
#: the specification outside the repository, which a user who clones the project does not have
UNSHIPPED = "PHYSICS.md"
_SKIP_DIRS = {".git", ".venv", "venv", "node_modules", "__pycache__", "build", "dist", ".pytest_cache"}
_TEXT = {".py", ".md", ".toml", ".txt", ".rst", ".cfg", ".ini", ".yml", ".yaml", ".sh", ".html", ".js", ""}
_ANCHOR = re.compile(r"physics\.md#([A-Za-z0-9_\-]+)")


def github_anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"`([^`]*)`", r"\1", heading.strip()).lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def headings(markdown: str) -> set[str]:
    """Anchors of the ATX headings of ``markdown`` (outside fenced code)."""
    out, fenced = set(), False
    for line in markdown.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and (m := re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)):
            out.add(github_anchor(m.group(1)))
    return out


def text_files(root: Path) -> list[Path]:
    """The text files of the project under ``root``: git's tracked and untracked-but-not-ignored files
    when ``root`` is a work tree (so recordings and reports left in ignored folders do not count),
    else every file outside version control, build outputs and environments."""
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=root,
                             capture_output=True, check=True, text=True).stdout
        paths = [root / name for name in out.split("\0") if name]
    except (OSError, subprocess.CalledProcessError):
        paths = []
        for folder, dirs, names in os.walk(root):
            dirs[:] = [d for d in dirs if d not in _SKIP_DIRS and not d.endswith(".egg-info")]
            paths += [Path(folder) / name for name in names]
    return sorted(p for p in paths if p.suffix in _TEXT and p.is_file() and p.stat().st_size < 2_000_000)


def citation_problems(root: Path, physics: Path, skip: tuple[Path, ...] = ()) -> list[str]:
    """``file:line`` of every citation of the unshipped specification and of every
    ``physics.md#anchor`` that is not a heading of ``physics``."""
    anchors = headings(physics.read_text(encoding="utf-8"))
    problems = []
    for path in text_files(root):
        if path in skip:
            continue
        for i, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            where = f"{path.relative_to(root)}:{i}"
            if UNSHIPPED in line:
                problems.append(f"{where} cites {UNSHIPPED} (cite docs/physics.md#<section>)")
            problems += [f"{where} #{m.group(1)} is no heading of docs/physics.md"
                         for m in _ANCHOR.finditer(line) if m.group(1) not in anchors]
    return problems


def test_github_anchor_rule():
    assert github_anchor("Implicit springs and the stick/slip active set") == \
        "implicit-springs-and-the-stickslip-active-set"
    assert github_anchor("Contact damping: lubrication or dashpot") == "contact-damping-lubrication-or-dashpot"
    assert github_anchor("Explicit contacts (no lubrication)") == "explicit-contacts-no-lubrication"
    assert headings("# A b\n```\n# not a heading\n```\n## C_d `e`\n") == {"a-b", "c_d-e"}


def test_physics_doc_has_the_model_sections():
    anchors = headings(PHYSICS.read_text(encoding="utf-8"))
    for section in ("units-and-conventions", "flow-protocols", "stokes-drag", "lubrication", "contacts",
                    "velocity-solve", "time-step", "stress", "measurements", "energy-ledger",
                    "what-the-paper-found"):
        assert section in anchors, f"docs/physics.md has no section #{section}"


def test_repository_cites_only_existing_sections_of_docs_physics():
    problems = citation_problems(ROOT, PHYSICS, skip=(Path(__file__).resolve(),))
    assert not problems, "\n".join(problems)
    cited = [p for p in text_files(ROOT) if p != PHYSICS and "docs/physics.md#" in p.read_text(errors="replace")]
    assert len(cited) >= 5, "the docstrings should cite docs/physics.md by section"


def test_citation_check_flags_planted_mistakes(tmp_path):
    """In a folder that is not a git work tree (the walk's rules: .venv is skipped)."""
    (tmp_path / "docs").mkdir()
    physics = tmp_path / "docs" / "physics.md"
    physics.write_text("# Model\n## Contacts\n### Stick/slip set\n")
    (tmp_path / "good.py").write_text('"""See docs/physics.md#contacts and physics.md#stickslip-set."""\n')
    (tmp_path / "old.py").write_text(f"# see {UNSHIPPED}\n")
    (tmp_path / "README.md").write_text("text\n[x](docs/physics.md#friction)\n")
    (tmp_path / ".venv").mkdir()
    (tmp_path / ".venv" / "ignored.py").write_text(f"# {UNSHIPPED}\n")
    problems = citation_problems(tmp_path, physics)
    assert len(problems) == 2, problems
    assert problems[0].startswith("README.md:2 #friction") or problems[1].startswith("README.md:2 #friction")
    assert any(p.startswith("old.py:1 cites") for p in problems)


_LINK = re.compile(r"\]\(([^)\s]+)\)")


def broken_links(root: Path) -> list[str]:
    """``file:line target`` of every relative Markdown link (``[text](path)``, images included) of
    the project's ``.md`` files whose path does not exist, taken from the linking file's folder."""
    problems = []
    for path in text_files(root):
        if path.suffix != ".md":
            continue
        fenced = False
        for i, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if line.startswith("```"):
                fenced = not fenced
            if fenced:
                continue
            for target in _LINK.findall(line):
                if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
                    continue  # a URL, or an anchor of the same file
                if not (path.parent / target.split("#", 1)[0]).exists():
                    problems.append(f"{path.relative_to(root)}:{i} {target}")
    return problems


def test_markdown_links_resolve():
    """The README links the measurement logs in docs/ and they link each other and their figures:
    every relative link must name a file that exists (moving a document breaks no link silently)."""
    problems = broken_links(ROOT)
    assert not problems, "\n".join(problems)


def test_link_check_flags_a_missing_file(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text("[b](b.md) [fig](fig.png) [web](https://x.org/y) [here](#top)\n")
    (tmp_path / "docs" / "b.md").write_text("[a](a.md#top)\n```\n[not a link](nowhere.md)\n```\n")
    assert broken_links(tmp_path) == ["docs/a.md:1 fig.png"]
