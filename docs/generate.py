"""The tables of results in README.md and the docs pages, generated from the result files.

    python docs/generate.py            # rewrite every generated block from the result files
    python docs/generate.py --check    # rewrite nothing; exit 1 naming every block that differs

A generated block is the text between a marker line ``<!-- generated: NAME ARGS -->`` and the
next ``<!-- /generated -->`` line, in ``README.md`` or a page under ``docs/``; everything between
the two is this script's and is replaced wholesale (edit the generator, never the block). The
blocks, :data:`GENERATORS`:

* ``leaderboard-summary PLANT``: one small table per plant, every row of
  ``results/benchmark/<PLANT>/leaderboard.json`` (its ``contenders`` order) with its violating
  share and Wilson interval on the columns of :data:`SUMMARY_COLUMNS` that the file has (a column
  an older file lacks is skipped and named), a chattering cell marked ⚠;
* ``leaderboard-digest PLANT``: per scenario of that file, the rows that hold every episode and
  the lowest violating share, and the rows that never hold or chatter;
* ``leaderboard-compact PLANT``: every row of that file on every scenario as violating /
  episodes, in tables of at most six columns;
* ``scenario-table SCENARIO``: one scenario's cells of both plants' leaderboards side by side
  (violating / episodes, interval, share of steps at the torque bound);
* ``paper-claims``: the paper's claims (:data:`CLAIMS`) as both plants' leaderboards test them.

A number in prose is an inline reference, ``<!-- cell PLANT SCENARIO FIELD ROW [ROW ...] -->TEXT<!--
/cell -->`` on one line: ``TEXT`` is rewritten from the cells (:func:`cell_text`; several rows give
a range over them; ``SCENARIO`` a column or ``*`` for a row's total over every column it ran; a
row label with spaces in double quotes). So a reading of the leaderboards cannot keep a number
the files no longer hold.

Only the result files are read (the JSON ``nsmooth benchmark`` writes; schema: ``contenders`` the
row order, ``scenarios`` a list of dicts with ``name``, ``cells[contender][scenario]`` with
``episodes``, ``violating``, ``share``, ``share_ci``, ``failed``, ``chattering``, ``saturated``,
optionally ``status`` and ``episodes_of``): no package is imported, so the script runs anywhere
the repository is checked out. ``tests/test_generated.py`` runs it on a copy of the repository
and fails when a committed block differs from what the files generate; the mkdocs build
(``docs/hooks.py``) fails on a page whose block differs.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shlex
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
BLOCK = re.compile(
    r"^(?P<open><!--\s*generated:\s*(?P<name>[\w-]+)(?P<args>[^>]*?)\s*-->)[ \t]*\n"
    r"(?P<body>.*?)"
    r"^(?P<close><!--\s*/generated\s*-->)[ \t]*$",
    flags=re.MULTILINE | re.DOTALL,
)
OPEN = re.compile(r"^<!--\s*generated:", flags=re.MULTILINE)
CELL = re.compile(
    r"(?P<open><!--[ \t]*cell[ \t]+(?P<args>[^>\n]*?)[ \t]*-->)"
    r"(?P<body>[^\n]*?)(?P<close><!--[ \t]*/cell[ \t]*-->)"
)
CELL_OPEN = re.compile(r"<!--[ \t]*cell[ \t]")
CELL_CLOSE = re.compile(r"<!--\s*/cell\s*-->")
CODE = re.compile(r"^(?P<fence>```|~~~).*?^(?P=fence)[ \t]*$|`[^`\n]+`", flags=re.MULTILINE | re.DOTALL)
"""Fenced code blocks and code spans: a reference written there is an example, not a number."""
SUMMARY_COLUMNS = ("paper", "initial-error", "spread20", "robust", "combo", "latency1-unknown")
"""The leaderboard columns the summary shows, where the file has them: the paper's claim, the
initial error alone, the unknown plant alone, both, the conditions of a real loop together, and a
delay nobody measured."""
PLANT_NAMES = ("pendulum", "scorbot")
CHATTER = "⚠"
_SPECIAL = re.compile(r"([\\`*_\[\]<>|])")


class Stale(Exception):
    """A committed block differs from what the result files generate."""


def leaderboard(root: Path, plant: str) -> dict[str, Any]:
    """``results/benchmark/<plant>/leaderboard.json`` of the checkout at ``root``."""
    path = root / "results" / "benchmark" / plant / "leaderboard.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path.relative_to(root)}: no leaderboard for plant {plant!r}")
    return json.loads(path.read_text(encoding="utf-8"))


def _label(text: str) -> str:
    """A row label as Markdown text (a user's ``module:factory`` may hold markup characters)."""
    return _SPECIAL.sub(r"\\\1", text)


def _number(value: Any) -> float:
    """A JSON number (``null`` for a number the run has not: NaN)."""
    return math.nan if value is None else float(value)


def _not_run(cell: dict[str, Any] | None) -> bool:
    return cell is None or cell.get("status") == "not run"


def share_text(cell: dict[str, Any] | None) -> str:
    """A cell's violating share with its Wilson 95 % interval, ``0.05 [0.02, 0.11]``; ``⚠`` after
    it for a chattering cell, ``(k of n)`` for a contender that ran the first ``k`` of the
    column's ``n`` episodes; ``*not run*`` for a cell outside the contender's subset, ``–`` for a
    cell the file does not hold or without a share."""
    if cell is None:
        return "–"
    if cell.get("status") == "not run":
        return "*not run*"
    share = _number(cell.get("share"))
    lo, hi = (_number(x) for x in (cell.get("share_ci") or (None, None)))
    if math.isnan(share):
        return "–"
    text = f"{share:.2f}" + ("" if math.isnan(lo) or math.isnan(hi) else f" [{lo:.2f}, {hi:.2f}]")
    if "episodes_of" in cell:
        text += f" ({cell['episodes']} of {cell['episodes_of']})"
    return text + (f" {CHATTER}" if cell.get("chattering") else "")


def _scenario_names(board: dict[str, Any]) -> list[str]:
    return [s["name"] for s in board["scenarios"]]


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(row) + " |" for row in rows),
    ]


def leaderboard_summary(root: Path, plant: str) -> str:
    """``leaderboard-summary PLANT``: every row's share on :data:`SUMMARY_COLUMNS` (those the
    file has), with a line saying what the cells mean and which columns the file lacks."""
    board = leaderboard(root, plant)
    names = _scenario_names(board)
    columns = [c for c in SUMMARY_COLUMNS if c in names]
    missing = [c for c in SUMMARY_COLUMNS if c not in names]
    rows = [
        [_label(c), *(share_text(board["cells"].get(c, {}).get(n)) for n in columns)]
        for c in board["contenders"]
    ]
    lines = [
        f"**{board['env_id']}**, suite `{board['suite']}`: {len(board['contenders'])} rows, "
        f"{len(columns)} of the {len(names)} scenarios"
        + (f" (this file has no {', '.join(f'`{c}`' for c in missing)})" if missing else "")
        + ".",
        "",
        *_table(["contender", *(f"`{c}`" for c in columns)], rows),
    ]
    return "\n".join(lines)


def _rows_where(board: dict[str, Any], test: Callable[[dict[str, Any]], bool], scenario: str) -> list[str]:
    cells = board["cells"]
    return [
        c for c in board["contenders"] if not _not_run(cells[c].get(scenario)) and test(cells[c][scenario])
    ]


def _capped(row: str, cell: dict[str, Any]) -> str:
    """A row's label, with ``(k of n)`` where it ran the first ``k`` of the column's ``n`` episodes."""
    of = f" ({cell['episodes']} of {cell['episodes_of']})" if "episodes_of" in cell else ""
    return _label(row) + of


def _names(rows: list[str]) -> str:
    return ", ".join(_label(r) for r in rows) if rows else "none"


def leaderboard_digest(root: Path, plant: str) -> str:
    """``leaderboard-digest PLANT``: per scenario, the rows with no violating episode and the
    lowest share; then the rows that leave in every episode of every scenario they ran, and the
    rows with a chattering cell (and where)."""
    board = leaderboard(root, plant)
    names = _scenario_names(board)
    episodes = {s["name"]: s.get("episodes", "–") for s in board["scenarios"]}
    cells = board["cells"]
    table = []
    for n in names:
        ran = _rows_where(board, lambda _: True, n)
        shares = {c: _number(cells[c][n].get("share")) for c in ran}
        shares = {c: s for c, s in shares.items() if not math.isnan(s)}
        held = [_capped(c, cells[c][n]) for c in ran if cells[c][n].get("violating") == 0]
        low = "–"
        if shares and not held:
            least = min(shares.values())
            low = f"{least:.2f} ({_names([c for c, s in shares.items() if s == least])})"
        elif held:
            low = "0.00"
        table.append([f"`{n}`", str(episodes[n]), ", ".join(held) or "none", low])
    never = [
        c
        for c in board["contenders"]
        if any(not _not_run(cells[c].get(n)) for n in names)
        and all(_not_run(cells[c].get(n)) or _number(cells[c][n].get("share")) == 1.0 for n in names)
    ]
    chatter = [
        f"{_label(c)} ({', '.join(f'`{n}`' for n in names if (cells[c].get(n) or {}).get('chattering'))})"
        for c in board["contenders"]
        if any((cells[c].get(n) or {}).get("chattering") for n in names)
    ]
    lines = [
        f"**{board['env_id']}** (`results/benchmark/{plant}/leaderboard.json`, suite `{board['suite']}`, "
        f"{len(board['contenders'])} rows):",
        "",
        *_table(["scenario", "episodes", "rows with no violating episode", "lowest violating share"], table),
        "",
        f"Leave the funnel in every episode of every scenario they ran: {_names(never)}.",
        "",
        f"Chattering ({CHATTER}) somewhere: " + ("; ".join(chatter) if chatter else "none") + ".",
    ]
    return "\n".join(lines)


def _cell_text(cell: dict[str, Any] | None) -> str:
    """``k/n [lo, hi], s % at the bound`` (``⚠`` chattering), for :func:`scenario_table`."""
    if _not_run(cell):
        return "*not run*" if cell else "–"
    lo, hi = (_number(x) for x in cell.get("share_ci") or (None, None))
    of = f" of {cell['episodes_of']}" if "episodes_of" in cell else ""
    text = f"{cell['violating']}/{cell['episodes']}{of} [{lo:.2f}, {hi:.2f}]"
    saturated = _number(cell.get("saturated"))
    if not math.isnan(saturated):
        text += f", {saturated:.1%} at the bound"
    if cell.get("failed"):
        text += f", {cell['failed']} failed"
    return text + (f" {CHATTER}" if cell.get("chattering") else "")


def scenario_table(root: Path, scenario: str) -> str:
    """``scenario-table SCENARIO``: the scenario's cells of every plant's leaderboard, one row per
    contender (the plants' rows in order, each once); a plant whose file lacks the scenario is
    named, not tabulated."""
    boards = {p: leaderboard(root, p) for p in PLANT_NAMES}
    having = [p for p, b in boards.items() if scenario in _scenario_names(b)]
    lacking = [p for p in PLANT_NAMES if p not in having]
    if not having:
        return (
            f"*The shipped leaderboards have no `{scenario}` column yet* (`nsmooth benchmark --suite full`)."
        )
    rows: list[str] = []
    for p in having:
        rows += [c for c in boards[p]["contenders"] if c not in rows]
    table = [
        [_label(c), *(_cell_text(boards[p]["cells"].get(c, {}).get(scenario)) for p in having)] for c in rows
    ]
    lines = _table(["contender", *(boards[p]["env_id"] for p in having)], table)
    if lacking:
        lines += ["", f"No `{scenario}` column in the leaderboard of {', '.join(lacking)} yet."]
    return "\n".join(lines)


COMPACT_COLUMNS = 6
"""The most scenario columns a compact table has."""


def _compact(cell: dict[str, Any] | None) -> str:
    """``k/n`` (violating / episodes), bold where none violates, ``⚠`` chattering, ``·`` not run."""
    if _not_run(cell):
        return "·" if cell else "–"
    text = f"{cell['violating']}/{cell['episodes']}"
    return (f"**{text}**" if cell["violating"] == 0 else text) + (
        f" {CHATTER}" if cell.get("chattering") else ""
    )


def leaderboard_compact(root: Path, plant: str) -> str:
    """``leaderboard-compact PLANT``: every row on every scenario as ``k/n``, in tables of at most
    :data:`COMPACT_COLUMNS` columns (a page 1280 px wide shows each whole)."""
    board = leaderboard(root, plant)
    names = _scenario_names(board)
    parts = -(-len(names) // COMPACT_COLUMNS)
    size = -(-len(names) // parts)
    lines = [
        "Each cell: violating episodes / episodes (**bold**: none left the funnel; "
        f"{CHATTER}: chattering; ·: not run, the contender runs a subset)."
    ]
    for part in (names[k : k + size] for k in range(0, len(names), size)):
        rows = [
            [_label(c), *(_compact(board["cells"].get(c, {}).get(n)) for n in part)]
            for c in board["contenders"]
        ]
        lines += ["", *_table(["contender", *(f"`{n}`" for n in part)], rows)]
    return "\n".join(lines)


BLF = ("BLF-CESN-WO", "BLF-CESN-WF", "BLF-CESN-WDF")
QLF = ("QLF-CMAC-WO", "QLF-CESN-WO", "QLF-CESN-WF", "QLF-CESN-WDF")
CLAIMS = (
    ("BLF-CESN-WO, -WF, -WDF on `paper`: violating / episodes (max ξ)", "cells", BLF, ("paper",)),
    ("QLF-CMAC-WO, QLF-CESN-WO, -WF, -WDF on `paper`", "cells", QLF, ("paper",)),
    (
        "Table I: steady-state RMS error of QLF-CESN-WO ÷ QLF-CMAC-WO on `paper`",
        "ratio",
        ("QLF-CESN-WO", "QLF-CMAC-WO"),
        ("paper",),
    ),
    (
        "BLF-CESN-WO at a slower control period, `dt2ms` · `dt5ms`",
        "cells",
        ("BLF-CESN-WO",),
        ("dt2ms", "dt5ms"),
    ),
    ("BLF-CESN-WO, -WF, -WDF with an unknown plant and initial error, `robust`", "cells", BLF, ("robust",)),
)
"""The paper's claims as the leaderboards test them: ``(claim, kind, rows, scenarios)``; kind
``cells``: each row's cell on each scenario (``⚠`` chattering), ``ratio``: the first row's
steady-state RMS error over the second's."""


def _claim(board: dict[str, Any], kind: str, rows: tuple[str, ...], scenarios: tuple[str, ...]) -> str:
    names = _scenario_names(board)
    cells = board["cells"]
    present = [n for n in scenarios if n in names]
    if not present or any(r not in cells for r in rows):
        return "–"
    if kind == "ratio":
        a, b = (_number(cells[r][present[0]].get("rms_ss")) for r in rows)
        return "–" if math.isnan(a) or math.isnan(b) or b == 0 else f"{a / b:.2f}"
    parts = []
    for r in rows:
        for n in present:
            cell = cells[r][n]
            if _not_run(cell):
                parts.append("*not run*")
                continue
            xi = _number(cell.get("max_xi"))
            text = f"{cell['violating']}/{cell['episodes']}" + ("" if math.isnan(xi) else f" ({xi:.3g})")
            parts.append(text + (f" {CHATTER}" if cell.get("chattering") else ""))
    return " · ".join(parts)


def paper_claims(root: Path) -> str:
    """``paper-claims``: :data:`CLAIMS` read from both plants' leaderboards (``–`` where a file
    has not the rows or the scenario)."""
    boards = {p: leaderboard(root, p) for p in PLANT_NAMES}
    rows = [[claim, *(_claim(boards[p], kind, r, s) for p in PLANT_NAMES)] for claim, kind, r, s in CLAIMS]
    return "\n".join(_table(["claim", *(boards[p]["env_id"] for p in PLANT_NAMES)], rows))


CELL_FIELDS = ("count", "failed", "share", "ci", "rms")
"""What an inline reference prints (:func:`cell_text`): ``count`` violating / episodes (``33/100``),
``failed`` the failed episodes (a fall, a non-finite state), ``share`` the violating share
(``0.33``), ``ci`` its Wilson interval (``[0.25, 0.43]``), ``rms`` the steady RMS tracking error in
mrad, two significant digits (``2.0``, ``250``; a row without one, failed or fallen, is refused)."""


def _range(values: list[float], fmt: Callable[[float], str]) -> str:
    low, high = fmt(min(values)), fmt(max(values))
    return low if low == high else f"{low}–{high}"


def _mrad(value: float) -> str:
    """Mrad to two significant digits without an exponent (``0.048``, ``2.0``, ``15``, ``250``)."""
    mrad = 1e3 * value
    return f"{mrad:.0f}" if abs(mrad) >= 99.5 else f"{mrad:#.2g}".rstrip(".")


def _masked(text: str) -> str:
    """``text`` with its code (:data:`CODE`) blanked, every other character where it was."""
    return CODE.sub(lambda m: "".join(c if c == "\n" else " " for c in m[0]), text)


def cell_text(board: dict[str, Any], plant: str, scenario: str, field: str, *rows: str) -> str:
    """The text of an inline reference (module docstring, :data:`CELL_FIELDS`) on ``board``
    (``plant``'s leaderboard): several ``rows`` give a range (``15–20/20``); ``scenario`` one
    column or ``*`` (a row's counts summed over every column it ran; ``count`` and ``failed``
    only). ``ValueError`` names a row, column or field the file does not hold."""
    if field not in CELL_FIELDS:
        raise ValueError(f"cell field {field!r}; known: {', '.join(CELL_FIELDS)}")
    if not rows:
        raise ValueError("an inline reference names at least one row")
    cells = []
    for row in rows:
        if row not in board["cells"]:
            raise ValueError(f"{plant}: no row {row!r} in its leaderboard")
        run = {name: c for name, c in board["cells"][row].items() if not _not_run(c)}
        if scenario == "*":
            if field not in ("count", "failed"):
                raise ValueError(f"cell {row} *: a row's total is a count, not {field!r}")
            cells.append({k: sum(c[k] for c in run.values()) for k in ("violating", "episodes", "failed")})
        elif scenario not in run:
            raise ValueError(f"{plant}: row {row!r} has no cell {scenario!r} that ran")
        else:
            cells.append(run[scenario])
    if field == "count":
        episodes = {c["episodes"] for c in cells}
        if len(episodes) > 1:
            raise ValueError(f"{plant} {scenario}: a range over different episode counts")
        return f"{_range([c['violating'] for c in cells], str)}/{episodes.pop()}"
    if field == "failed":
        return _range([c["failed"] for c in cells], str)
    if field == "share":
        return _range([_number(c["share"]) for c in cells], lambda v: f"{v:.2f}")
    if field == "ci":
        if len(cells) > 1:
            raise ValueError(f"{plant} {scenario}: an interval is one cell's")
        lo, hi = (_number(x) for x in cells[0]["share_ci"])
        return f"[{lo:.2f}, {hi:.2f}]"
    values = [_number(c["rms_ss"]) for c in cells]
    if any(math.isnan(v) for v in values):
        bare = [row for row, v in zip(rows, values, strict=True) if math.isnan(v)]
        raise ValueError(f"{plant} {scenario}: no steady RMS for {', '.join(bare)} (failed or fell)")
    return _range(values, _mrad)


def expand_cells(text: str, root: Path, where: str = "") -> str:
    """``text`` with every inline reference's ``TEXT`` rewritten (:func:`cell_text`); one in code
    (:data:`CODE`) is left as written."""
    masked = _masked(text)
    matches = list(CELL.finditer(masked))  # the references outside code
    found, closers = {m.start() for m in matches}, {m.end() for m in matches}
    unclosed = [m for m in CELL_OPEN.finditer(masked) if m.start() not in found]
    unclosed += [m for m in CELL_CLOSE.finditer(masked) if m.end() not in closers]
    unclosed.sort(key=lambda m: m.start())
    if unclosed:
        line = masked.count("\n", 0, unclosed[0].start()) + 1
        raise ValueError(f"{where}:{line}: a `<!-- cell ... -->` and its `<!-- /cell -->` not on one line")
    lines = zip(text.splitlines(), masked.splitlines(), strict=True)  # a line of code: not a start
    starts = [
        n for n, (a, b) in enumerate(lines, 1) if CELL_OPEN.match(a.lstrip()) and CELL_OPEN.match(b.lstrip())
    ]
    if starts:  # Markdown reads a line that opens with a comment as an HTML block: a broken paragraph
        raise ValueError(f"{where}:{starts[0]}: an inline reference may not begin a line (a word first)")

    boards: dict[str, dict[str, Any]] = {}

    def replace(match: re.Match) -> str:
        try:
            args = shlex.split(match["args"])  # an unbalanced quote: named below
            if args and args[0] not in boards:
                boards[args[0]] = leaderboard(root, args[0])
            if len(args) < 4:
                raise ValueError("PLANT SCENARIO FIELD ROW [ROW ...]")
            body = cell_text(boards[args[0]], *args)
        except (ValueError, KeyError, FileNotFoundError) as exc:
            raise ValueError(f"{where}: {match['open']}: {exc}") from exc
        return f"{match['open']}{body}{match['close']}"

    out, last = [], 0
    for match in matches:  # filled from the original text
        out += [text[last : match.start()], replace(CELL.match(text, match.start()))]
        last = match.end()
    return "".join([*out, text[last:]])


GENERATORS: dict[str, Callable[..., str]] = {
    "leaderboard-summary": leaderboard_summary,
    "leaderboard-digest": leaderboard_digest,
    "leaderboard-compact": leaderboard_compact,
    "scenario-table": scenario_table,
    "paper-claims": paper_claims,
}


def pages(root: Path) -> Iterator[Path]:
    """The files that may hold generated blocks: ``README.md`` and every page under ``docs/``."""
    if (root / "README.md").is_file():
        yield root / "README.md"
    yield from sorted((root / "docs").rglob("*.md"))


def expand(text: str, root: Path, where: str = "") -> str:
    """``text`` with every generated block's body and every inline reference rewritten from the
    result files under ``root`` (``ValueError``: an unknown name, or a marker without its closing
    line)."""
    if CELL_OPEN.search(text) or CELL_CLOSE.search(text):
        text = expand_cells(text, root, where)
    if len(OPEN.findall(text)) != len(BLOCK.findall(text)):
        raise ValueError(
            f"{where}: a `<!-- generated: ... -->` marker without its `<!-- /generated -->` line"
        )

    def replace(match: re.Match) -> str:
        name, args = match["name"], match["args"].split()
        if name not in GENERATORS:
            raise ValueError(f"{where}: unknown generated block {name!r}; known: {', '.join(GENERATORS)}")
        return f"{match['open']}\n\n{GENERATORS[name](root, *args)}\n\n{match['close']}"

    return BLOCK.sub(replace, text)


def has_generated(text: str) -> bool:
    """Whether ``text`` holds a generated block or an inline reference."""
    return bool(OPEN.search(text) or CELL_OPEN.search(text) or CELL_CLOSE.search(text))


def stale(root: Path = ROOT) -> list[str]:
    """The files under ``root`` whose generated blocks differ from what the result files give."""
    out = []
    for path in pages(root):
        text = path.read_text(encoding="utf-8")
        if has_generated(text) and expand(text, root, str(path.relative_to(root))) != text:
            out.append(str(path.relative_to(root)))
    return out


def write(root: Path = ROOT) -> list[str]:
    """Rewrite every generated block under ``root``; return the files changed. Every page is
    expanded before any is written: a marker the files cannot fill leaves every page as it was."""
    new = {}
    for path in pages(root):
        text = path.read_text(encoding="utf-8")
        if has_generated(text):
            expanded = expand(text, root, str(path.relative_to(root)))
            if expanded != text:
                new[path] = expanded
    for path, text in new.items():
        path.write_text(text, encoding="utf-8")
    return [str(path.relative_to(root)) for path in new]


def main(argv: list[str] | None = None) -> int:
    """The command line (module docstring): 0 done (or nothing stale), 1 stale under ``--check``,
    2 a marker the result files cannot fill (named on stderr; nothing written)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="rewrite nothing; exit 1 if a block is stale")
    parser.add_argument("--root", type=Path, default=ROOT, help="the checkout (default: this one)")
    args = parser.parse_args(argv)
    if args.check:
        try:
            files = stale(args.root)
        except (ValueError, FileNotFoundError) as exc:  # a marker the files cannot fill: named
            print(exc, file=sys.stderr)
            return 2
        for name in files:
            print(f"{name}: generated blocks differ from the result files (run python docs/generate.py)")
        return 1 if files else 0
    try:
        changed = write(args.root)
    except (ValueError, FileNotFoundError) as exc:
        print(exc, file=sys.stderr)
        return 2
    for name in changed:
        print(f"rewrote {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
