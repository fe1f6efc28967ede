"""The tables of results in README.md and the docs pages are what ``docs/generate.py`` makes of
the result files: the committed blocks equal a fresh run of the generator on a copy of the
repository, a changed result file makes ``--check`` fail until the generator runs, and the
generator reads the leaderboard schema as documented (row order, missing columns, chattering,
subsets)."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
SCRIPT = Path("docs") / "generate.py"


def _generate():
    """``docs/generate.py`` as a module (it is not part of a package)."""
    spec = importlib.util.spec_from_file_location("nsmooth_docs_generate", ROOT / SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _copy(dest: Path) -> Path:
    """What the generator reads and writes: the README, the pages (and the script), the
    leaderboards."""
    shutil.copy(ROOT / "README.md", dest / "README.md")
    shutil.copytree(ROOT / "docs", dest / "docs", ignore=shutil.ignore_patterns("__pycache__"))
    for board in (ROOT / "results" / "benchmark").glob("*/leaderboard.json"):
        (dest / board.relative_to(ROOT)).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(board, dest / board.relative_to(ROOT))
    return dest


def _run(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(root / SCRIPT), *args], cwd=root, capture_output=True, text=True, timeout=120
    )


def _text_files(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): p.read_text(encoding="utf-8")
        for p in [root / "README.md", *sorted((root / "docs").rglob("*.md"))]
    }


def test_committed_blocks_are_what_the_result_files_generate(tmp_path):
    copy = _copy(tmp_path)
    done = _run(copy)
    assert done.returncode == 0, done.stderr
    committed, fresh = _text_files(ROOT), _text_files(copy)
    stale = sorted(name for name in committed if committed[name] != fresh[name])
    assert not stale, f"run `python docs/generate.py` and commit: {stale} differ from the result files"
    assert any("<!-- generated: leaderboard-summary" in text for text in committed.values())


def test_check_fails_after_a_result_file_changes_and_passes_once_regenerated(tmp_path):
    copy = _copy(tmp_path)
    assert _run(copy, "--check").returncode == 0
    path = copy / "results" / "benchmark" / "pendulum" / "leaderboard.json"
    board = json.loads(path.read_text())
    row = board["contenders"][0]
    board["cells"][row]["paper"].update(violating=0, share=0.0, share_ci=[0.0, 0.7935], chattering=True)
    path.write_text(json.dumps(board))
    done = _run(copy, "--check")
    assert done.returncode == 1
    assert "README.md" in done.stdout
    assert _run(copy).returncode == 0
    assert f"| {row} | 0.00 [0.00, 0.79] ⚠ |" in (copy / "README.md").read_text()
    assert _run(copy, "--check").returncode == 0


def _cell(violating: int, episodes: int, lo: float, hi: float, **extra) -> dict:
    return {
        "episodes": episodes,
        "violating": violating,
        "share": violating / episodes,
        "share_ci": [lo, hi],
        "failed": 0,
        "rms_ss": 1e-3,
        "max_xi": 0.9,
        **extra,
    }


def _board(root: Path, plant: str = "pendulum", env_id: str = "BLFPendulum-v0") -> None:
    """A leaderboard in the new schema: three contenders in a non-alphabetical order, a
    scenario the summary does not show (``long``), none of ``initial-error`` and
    ``latency1-unknown``."""
    not_run = {"status": "not run", "episodes": 0, "episodes_of": 100, "violating": None, "share": None}
    cells = {
        "ZETA": {
            "paper": _cell(0, 1, 0.0, 0.7935),
            "robust": _cell(0, 100, 0.0, 0.037, chattering=True, saturated=0.4),
            "long": _cell(20, 20, 0.839, 1.0),
            "combo": _cell(3, 100, 0.0103, 0.0846, chattering=False, saturated=0.012),
        },
        "ALPHA": {
            "paper": _cell(1, 1, 0.2065, 1.0),
            "robust": _cell(2, 10, 0.0567, 0.5098, episodes_of=100),
            "long": _cell(0, 20, 0.0, 0.161),
            "combo": not_run,
        },
        "NOSTEADY": {"long": _cell(20, 20, 0.839, 1.0, rms_ss=None)},
        "MID_1": {
            "paper": _cell(0, 1, 0.0, 0.7935),
            "robust": _cell(100, 100, 0.963, 1.0, failed=7, rms_ss=0.25),
            "long": _cell(20, 20, 0.839, 1.0),
            "combo": _cell(100, 100, 0.963, 1.0),
        },
    }
    board = {
        "env_id": env_id,
        "suite": "full",
        "contenders": ["ZETA", "ALPHA", "MID_1"],
        "scenarios": [
            {"name": n, "episodes": e}
            for n, e in (("paper", 1), ("robust", 100), ("long", 20), ("combo", 100))
        ],
        "cells": cells,
    }
    folder = root / "results" / "benchmark" / plant
    folder.mkdir(parents=True)
    (folder / "leaderboard.json").write_text(json.dumps(board))


def test_summary_reads_the_schema(tmp_path):
    _board(tmp_path)
    lines = _generate().leaderboard_summary(tmp_path, "pendulum").splitlines()
    table = [line for line in lines if line.startswith("|")]
    assert table[0] == "| contender | `paper` | `robust` | `combo` |"  # long skipped, the order kept
    assert table[2:] == [
        "| ZETA | 0.00 [0.00, 0.79] | 0.00 [0.00, 0.04] ⚠ | 0.03 [0.01, 0.08] |",
        "| ALPHA | 1.00 [0.21, 1.00] | 0.20 [0.06, 0.51] (10 of 100) | *not run* |",
        "| MID\\_1 | 0.00 [0.00, 0.79] | 1.00 [0.96, 1.00] | 1.00 [0.96, 1.00] |",
    ]
    assert "3 rows, 3 of the 4 scenarios" in lines[0]
    assert "no `initial-error`, `spread20`, `latency1-unknown`" in lines[0]


def test_a_column_one_leaderboard_lacks_is_named_not_tabulated(tmp_path):
    _board(tmp_path, "pendulum")
    _board(tmp_path, "scorbot", "BLFScorbot-v0")
    generate = _generate()
    table = generate.scenario_table(tmp_path, "combo").splitlines()
    assert table[0] == "| contender | BLFPendulum-v0 | BLFScorbot-v0 |"
    assert table[2] == (
        "| ZETA | 3/100 [0.01, 0.08], 1.2% at the bound | 3/100 [0.01, 0.08], 1.2% at the bound |"
    )
    assert "*not run*" in table[3]
    assert generate.scenario_table(tmp_path, "dt5ms").startswith("*The shipped leaderboards have no `dt5ms`")
    digest = generate.leaderboard_digest(tmp_path, "pendulum")
    assert "| `robust` | 100 | ZETA | 0.00 |" in digest
    assert "| `combo` | 100 | none | 0.03 (ZETA) |" in digest
    assert "every episode of every scenario they ran: none." in digest
    assert "Chattering (⚠) somewhere: ZETA (`robust`)." in digest


def test_a_block_the_generator_does_not_know_or_that_is_not_closed_fails(tmp_path):
    generate = _generate()
    _board(tmp_path)
    with pytest.raises(ValueError, match="unknown generated block 'nonsense'"):
        generate.expand("<!-- generated: nonsense -->\n<!-- /generated -->\n", tmp_path, "page.md")
    with pytest.raises(ValueError, match="without its"):
        generate.expand("<!-- generated: leaderboard-summary pendulum -->\ntext\n", tmp_path, "page.md")
    text = "before\n<!-- generated: leaderboard-summary pendulum -->\nold text\n<!-- /generated -->\nafter\n"
    new = generate.expand(text, tmp_path, "page.md")
    assert new.startswith("before\n<!-- generated: leaderboard-summary pendulum -->\n\n**BLFPendulum-v0**")
    assert new.endswith("\n\n<!-- /generated -->\nafter\n") and "old text" not in new
    assert generate.expand(new, tmp_path, "page.md") == new  # a second run changes nothing


def test_paper_claims_read_the_rows_they_name_and_dash_what_a_file_lacks(tmp_path):
    for plant, env_id in (("pendulum", "BLFPendulum-v0"), ("scorbot", "BLFScorbot-v0")):
        cells = {
            "QLF-CESN-WO": {"paper": _cell(1, 1, 0.2065, 1.0, rms_ss=0.03)},
            "QLF-CMAC-WO": {"paper": _cell(1, 1, 0.2065, 1.0, rms_ss=0.12, max_xi=288.35, chattering=True)},
        }
        board = {
            "env_id": env_id,
            "suite": "full",
            "contenders": list(cells),
            "scenarios": [{"name": "paper", "episodes": 1}],
            "cells": cells,
        }
        folder = tmp_path / "results" / "benchmark" / plant
        folder.mkdir(parents=True)
        (folder / "leaderboard.json").write_text(json.dumps(board))
    rows = {line.split(" | ")[0]: line for line in _generate().paper_claims(tmp_path).splitlines()[2:]}
    assert rows["| Table I: steady-state RMS error of QLF-CESN-WO ÷ QLF-CMAC-WO on `paper`"].endswith(
        "| 0.25 | 0.25 |"
    )
    assert rows["| BLF-CESN-WO, -WF, -WDF on `paper`: violating / episodes (max ξ)"].endswith("| – | – |")
    assert rows["| BLF-CESN-WO at a slower control period, `dt2ms` · `dt5ms`"].endswith("| – | – |")


def test_a_number_in_prose_is_written_from_its_cell_and_a_stale_one_fails(tmp_path):
    """The inline references (docs/design.md#the-documentation-site): one cell's count, share,
    interval, failed episodes and steady RMS, a range over rows, a row's total over the columns it
    ran (a column it did not run left out), and the page is stale until regenerated."""
    generate = _generate()
    _board(tmp_path)

    def ref(args: str, text: str = "") -> str:
        return f"<!-- cell pendulum {args} -->{text}<!-- /cell -->"

    cases = {
        "robust count MID_1": "100/100",
        "robust failed MID_1": "7",
        "combo share ZETA": "0.03",
        "combo ci ZETA": "[0.01, 0.08]",
        "paper rms ZETA": "1.0",
        "robust rms MID_1": "250",  # no exponent past 99.5 mrad
        "long count ZETA ALPHA MID_1": "0–20/20",
        "paper count ZETA MID_1": "0/1",
        "* count ALPHA": "3/31",  # paper 1/1 + robust 2/10 (its 10 of 100) + long 0/20; combo not run
        "* count ZETA": "23/221",
    }
    for args, expected in cases.items():
        new = generate.expand(f"a {ref(args, 'old')} b", tmp_path, "p.md")
        assert new == f"a {ref(args, expected)} b", args
    page = tmp_path / "docs" / "page.md"
    page.parent.mkdir()
    page.write_text(f"MID_1 leaves {ref('robust count MID_1', '99/100')} of `robust`.\n")
    assert _run_script_on(tmp_path, "--check").returncode == 1
    assert _run_script_on(tmp_path).returncode == 0
    assert page.read_text() == f"MID_1 leaves {ref('robust count MID_1', '100/100')} of `robust`.\n"
    assert _run_script_on(tmp_path, "--check").returncode == 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ("robust count NOBODY", "no row 'NOBODY'"),
        ("dt5ms count ZETA", "no cell 'dt5ms' that ran"),
        ("combo count ALPHA", "no cell 'combo' that ran"),  # not run: no number to print
        ("robust size ZETA", "cell field 'size'"),
        ("robust count ZETA ALPHA", "different episode counts"),  # 100 and 10 episodes
        ("robust ci ZETA MID_1", "an interval is one cell's"),
        ("* rms ZETA", "a row's total is a count"),
        ("robust count", "PLANT SCENARIO FIELD ROW"),
        ("long rms NOSTEADY", "no steady RMS for NOSTEADY"),  # a row that fell has none: not nan
        ('robust count "ZETA', "No closing quotation"),
    ],
)
def test_an_inline_reference_the_files_cannot_fill_is_named_and_nothing_is_written(tmp_path, args, message):
    generate = _generate()
    _board(tmp_path)
    with pytest.raises(ValueError, match=message):
        generate.expand(f"a <!-- cell pendulum {args} -->x<!-- /cell -->", tmp_path, "p.md")
    page = tmp_path / "docs" / "page.md"
    page.parent.mkdir()
    good = "<!-- cell pendulum robust count ZETA -->y<!-- /cell -->"
    text = f"a <!-- cell pendulum {args} -->x<!-- /cell -->\nb {good}\n"
    page.write_text(text)
    done = _run_script_on(tmp_path)
    assert done.returncode == 2 and "page.md" in done.stderr and "Traceback" not in done.stderr
    assert page.read_text() == text  # the good reference on the page not rewritten either
    with pytest.raises(ValueError, match="not on one line"):
        generate.expand("a <!-- cell pendulum robust count ZETA -->x\n<!-- /cell -->", tmp_path, "p.md")
    with pytest.raises(ValueError, match="p.md:2: an inline reference may not begin a line"):
        generate.expand("ZETA\n<!-- cell pendulum robust count ZETA -->x<!-- /cell -->", tmp_path, "p.md")


def _run_script_on(root: Path, *args: str) -> subprocess.CompletedProcess:
    """``docs/generate.py`` of this checkout run on the files under ``root`` (``--root``)."""
    return subprocess.run(
        [sys.executable, str(ROOT / SCRIPT), "--root", str(root), *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_a_reference_in_code_is_an_example_and_a_bad_page_leaves_every_page_as_it_was(tmp_path):
    """A reference in a code span or a fenced block is left as written (one starting a line there
    is no paragraph break); a marker may not span lines; and ``write`` expands every page before
    writing any (a bad reference on a later page rewrote the README first)."""
    generate = _generate()
    _board(tmp_path)
    ref = "<!-- cell pendulum robust count ZETA -->old<!-- /cell -->"
    text = f"in `{ref}` code\n```\n{ref}\n```\nand {ref}\n"
    assert generate.expand(text, tmp_path, "p.md") == text.replace(
        f"and {ref}", f"and {ref.replace('old', '0/100')}"
    )
    with pytest.raises(ValueError, match="p.md:2: a `<!-- cell ... -->` and its `<!-- /cell -->` not on one"):
        generate.expand("a <!--\ncell pendulum robust count ZETA -->x<!-- /cell -->", tmp_path, "p.md")
    readme = tmp_path / "README.md"
    readme.write_text(f"ZETA: {ref}\n")
    (tmp_path / "docs" / "z").mkdir(parents=True)
    (tmp_path / "docs" / "z" / "page.md").write_text(
        "a <!-- cell pendulum robust count NOBODY -->x<!-- /cell -->\n"
    )
    done = _run_script_on(tmp_path)
    assert done.returncode == 2 and "no row 'NOBODY'" in done.stderr
    assert readme.read_text() == f"ZETA: {ref}\n"  # not rewritten before the bad page was found
