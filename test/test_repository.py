"""The repository stays readable and self-contained (no ROS needed, runs in well under a second).

* README.md is a short front page: at most 300 lines; the detail lives in docs/.
* Every relative link in README.md and docs/*.md points to a file or folder of the repository,
  and a ``#anchor`` into a markdown file names one of its headings (GitHub's slug rule).
* No tracked text file refers to what a person who clones the repository does not have: files
  next to the repository (a ``shared`` folder one level up), the design notes file, or numbers of
  an internal issue tracker.
"""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 300

# Built from pieces so that this file does not match its own patterns.
FORBIDDEN = [
    ("a path outside the repository", re.compile(re.escape("../" + "shared"))),
    ("the design notes file", re.compile(re.escape("DESIGN" + ".md"))),
    ("an issue-tracker number", re.compile("[Ii]ssue" + r" #?[0-9]")),
]

FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)
INLINE_CODE = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$", re.M)


def markdown_files() -> list[Path]:
    return [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))


def without_code(text: str) -> str:
    """Markdown text with fenced blocks and inline code removed (links there are not links)."""
    return INLINE_CODE.sub("", FENCE.sub("", text))


def github_slug(heading: str) -> str:
    """GitHub's anchor for a heading: rendered text, lower case, punctuation dropped, spaces -> '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)     # [text](url) -> text
    text = text.replace("`", "")
    text = re.sub(r"<[^>]+>", "", text)                            # inline HTML tags
    text = text.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading anchor of a markdown file, with GitHub's -1, -2 ... for repeated headings."""
    seen: dict[str, int] = {}
    out = set()
    for _, title in HEADING.findall(FENCE.sub("", path.read_text(encoding="utf-8"))):
        slug = github_slug(title)
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def broken_links(path: Path) -> list[str]:
    problems = []
    for target in LINK.findall(without_code(path.read_text(encoding="utf-8"))):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):         # http:, https:, mailto: ...
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        where = f"{path.relative_to(ROOT)}: ({target})"
        if ROOT not in dest.parents and dest != ROOT:
            problems.append(f"{where} leaves the repository")
        elif not dest.exists():
            problems.append(f"{where} does not exist")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            problems.append(f"{where} names no heading of {dest.relative_to(ROOT)}")
    return problems


#: generated or local folders, not the repository's content (what .gitignore leaves out)
UNTRACKED_DIRS = {".git", ".venv", "build", "install", "log", "output", "__pycache__",
                  ".ruff_cache", ".pytest_cache"}


def tracked_text_files() -> list[Path]:
    """The repository's files: ``git ls-files``, or, outside a git checkout (an unpacked
    archive), every file except the generated folders - never a skip."""
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return [p for p in ROOT.rglob("*") if p.is_file()
                and not UNTRACKED_DIRS.intersection(p.relative_to(ROOT).parts)
                and p.name != "env.sh"]
    files = []
    for name in out.stdout.decode().split("\0"):
        path = ROOT / name
        if name and path.is_file():
            files.append(path)
    return files


def read_text_or_none(path: Path) -> str | None:
    data = path.read_bytes()
    if b"\0" in data[:8192]:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def test_readme_is_a_short_front_page():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, \
        f"README.md has {n} lines (at most {README_MAX_LINES}): move detail to docs/"


def test_slug_rule_matches_github():
    assert github_slug("`mocap_ingest` — motion capture in, attitude state out") == \
        "mocap_ingest--motion-capture-in-attitude-state-out"
    assert github_slug("The demo (`scripts/demo`)") == "the-demo-scriptsdemo"
    assert github_slug("Building on a full ROS 2 Jazzy install") == "building-on-a-full-ros-2-jazzy-install"


def test_relative_links_in_readme_and_docs_resolve():
    files = markdown_files()
    assert (ROOT / "docs").is_dir() and len(files) > 1
    problems = [p for f in files for p in broken_links(f)]
    assert not problems, "broken links:\n" + "\n".join(problems)


def test_no_tracked_file_refers_outside_the_repository():
    hits = []
    for path in tracked_text_files():
        text = read_text_or_none(path)
        if text is None:
            continue
        for lineno, line in enumerate(text.splitlines(), 1):
            for what, pattern in FORBIDDEN:
                if pattern.search(line):
                    hits.append(f"{path.relative_to(ROOT)}:{lineno}: {what}: {line.strip()[:120]}")
    assert not hits, "say the substance instead:\n" + "\n".join(hits)
