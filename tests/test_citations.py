"""The repository cites only itself: every ``docs/<page>.md`` or ``docs/<page>.md#<anchor>`` that
the code, the tests, the pages and the README cite exists, and nothing cites the team's internal
notes (``SPEC``, ``DESIGN §``, ``STYLE.md``), which are not shipped.

Scanned: the tracked (``git ls-files``) ``.py`` files under the packages, ``benchmarks/``,
``tests/`` and ``examples/``, the Markdown under ``docs/`` and ``README.md``; this file aside, since
it names the patterns it forbids.

A page's anchors are the ones its Markdown source defines, as mkdocs.yml's extensions build them:
an explicit attribute list (``## Title { #id }``, or ``{: #id }`` under a block; ``attr_list``), a
raw HTML ``id="..."``, and the id the ``toc`` extension gives every heading without one (its
default slug: the heading's text without markup, reduced to ASCII, punctuation dropped,
lowercase, runs of spaces and hyphens as one hyphen; a repeated id gets ``_1``, ``_2``, ...).
Headings that only the build generates (the API pages' mkdocstrings objects, the env cards'
generated sections) are not anchors a citation may name: cite a hand-written section instead.
"""

from __future__ import annotations

import html
import re
import subprocess
import unicodedata
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
THIS = Path(__file__).resolve().relative_to(ROOT).as_posix()
PY_DIRS = ("nsmooth_envs", "controllers", "agents", "benchmarks", "tests", "examples")

# docs/model.md, docs/model.md#funnel, docs/model.md#pendulum, #scorbot (further anchors of the
# same page after a comma)
CITATION = re.compile(r"\bdocs/(?P<page>[\w./-]+?\.md)(?P<anchors>#[\w-]+(?:,\s*#[\w-]+)*)?")
ANCHOR = re.compile(r"#([\w-]+)")
# the internal notes, in any form the code used: SPEC §5, SPEC [A11], SPEC tags, SPEC's, DESIGN §3,
# STYLE.md (a word SPEC, not a name such as SPEC_ARGS)
INTERNAL = re.compile(r"SPEC §|SPEC \[A|\bSPEC\b|SPEC\.md|DESIGN §|DESIGN\.md|STYLE\.md")

FENCE = re.compile(r"^\s*(`{3,}|~{3,})")
ATX = re.compile(r"^ {0,3}(#{1,6})\s+(?P<text>.*?)\s*$")
SETEXT = re.compile(r"^ {0,3}(=+|-+)\s*$")
ATTR_LIST = re.compile(r"\{:?\s*(?P<body>[^{}]*)\}\s*$")
ATTR_ID = re.compile(r"(?:^|\s)#(?P<id>[^\s}]+)")
HTML_ID = re.compile(r"""<[A-Za-z][^>]*\sid\s*=\s*["'](?P<id>[^"']+)["']""")


def tracked_files() -> list[str]:
    """The scanned files, repository-relative, that exist in the work tree."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z", "--", *PY_DIRS, "docs", "README.md"],
            cwd=ROOT,
            capture_output=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError) as error:  # not a git checkout (a wheel, an sdist)
        pytest.skip(f"git ls-files failed: {error}")
    files = []
    for name in out.decode().split("\0"):
        if not name or name == THIS or not (ROOT / name).is_file():
            continue
        if (name.endswith(".py") and name.split("/", 1)[0] in PY_DIRS) or (
            name.endswith(".md") and (name.startswith("docs/") or name == "README.md")
        ):
            files.append(name)
    return sorted(files)


def slug(text: str) -> str:
    """The id mkdocs' ``toc`` extension gives a heading of Markdown ``text`` (its default
    ``slugify`` with the separator ``-``, applied to the heading's text without markup)."""
    text = re.sub(r"(`+)(.+?)\1", lambda m: m[2].strip(), text)  # code spans: their text
    text = re.sub(r"!\[[^\]]*\]\([^)]*\)", "", text)  # images
    text = re.sub(r"\[([^\]]*)\](?:\([^)]*\)|\[[^\]]*\])", r"\1", text)  # links: their text
    text = re.sub(r"<[^>]+>", "", text)  # raw HTML tags
    text = re.sub(r"(\*{1,3})(\S.*?\S|\S)\1", r"\2", text)  # *emphasis*, **strong**
    text = re.sub(r"(?<!\w)(_{1,3})(\S.*?\S|\S)\1(?!\w)", r"\2", text)  # _emphasis_ between words
    text = html.unescape(text)
    text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode("ascii")
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def unique(base: str, used: set[str]) -> str:
    """``base``, or ``base_1``, ``base_2``, ... if taken (``toc``'s rule for repeated ids)."""
    name, count = base, 0
    while name in used or not name:
        count += 1
        name = f"{base}_{count}"
    used.add(name)
    return name


def _headings_and_ids(lines: list[str]) -> tuple[list[str], set[str]]:
    """Outside fenced code: the texts of the headings without an explicit id, and every
    explicit id (attribute lists and raw HTML)."""
    headings, ids, fence = [], set(), None
    for k, line in enumerate(lines):
        opening = FENCE.match(line)
        if fence:
            if opening and opening[1][0] == fence[0] and len(opening[1]) >= len(fence):
                fence = None
            continue
        if opening:
            fence = opening[1]
            continue
        ids.update(m["id"] for m in HTML_ID.finditer(line))
        attrs = ATTR_LIST.search(line)
        explicit = [m["id"] for m in ATTR_ID.finditer(attrs["body"])] if attrs else []
        ids.update(explicit)
        text = None
        atx = ATX.match(line)
        if atx:
            text = re.sub(r"\s+#+\s*$", "", atx["text"])  # closing hashes
        elif (
            k + 1 < len(lines)
            and SETEXT.match(lines[k + 1])
            and line.strip()
            and not line.lstrip().startswith(("|", "-", "*", ">", "<"))
            and not FENCE.match(lines[k + 1])
        ):
            text = line.strip()
        if text is not None and not explicit:
            headings.append(text)
    return headings, ids


@cache
def anchors(page: Path) -> frozenset[str]:
    """Every anchor the Markdown source of ``page`` defines (module docstring)."""
    headings, used = _headings_and_ids(page.read_text(encoding="utf-8").splitlines())
    used = set(used)
    for text in headings:
        unique(slug(re.sub(r"\s*" + ATTR_LIST.pattern, "", text)), used)
    return frozenset(used)


def _lines():
    for name in tracked_files():
        for number, line in enumerate((ROOT / name).read_text(encoding="utf-8").splitlines(), 1):
            yield name, number, line


def test_slug_matches_toc():
    # the toc extension's default, as mkdocs.yml configures it (no slugify of its own)
    config = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    assert "slugify" not in config, "mkdocs.yml sets a toc slugify: make slug() here do the same"
    assert slug("`nsmooth_envs`: the benchmark") == "nsmooth_envs-the-benchmark"
    assert slug("A1 · The spring's length") == "a1-the-springs-length"
    assert (
        slug("Realism options: `action_delay`, `encoder_resolution`")
        == "realism-options-action_delay-encoder_resolution"
    )
    assert slug("Every name [`available()`](x.md) *lists*") == "every-name-available-lists"
    used: set[str] = set()
    assert [unique(slug("Info"), used) for _ in range(3)] == ["info", "info_1", "info_2"]


def test_every_cited_docs_page_and_anchor_exists():
    broken = []
    for name, number, line in _lines():
        for match in CITATION.finditer(line):
            page = ROOT / "docs" / match["page"]
            if not page.is_file():
                broken.append(f"{name}:{number}: {match[0]}: no page docs/{match['page']}")
                continue
            for anchor in ANCHOR.findall(match["anchors"] or ""):
                if anchor not in anchors(page):
                    broken.append(
                        f"{name}:{number}: {match[0]}: docs/{match['page']} defines no anchor #{anchor}"
                    )
    assert not broken, "citations of pages or anchors that do not exist:\n" + "\n".join(broken)


def test_nothing_cites_the_internal_notes():
    # SPEC.md, DESIGN.md and STYLE.md are working notes, never shipped: what the code relies on
    # is in docs/ (docs/model.md, docs/paper.md, docs/design.md), and the code cites that
    found = [f"{name}:{number}: {line.strip()}" for name, number, line in _lines() if INTERNAL.search(line)]
    assert not found, "cite docs/<page>.md#<anchor> instead of the internal notes:\n" + "\n".join(found)
