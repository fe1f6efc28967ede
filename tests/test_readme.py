"""Every fenced ``bash`` / ``sh`` / ``console`` command and every ``python`` snippet of README.md
runs and exits 0, in a temporary working directory, without writing into the checkout.

* A python snippet runs on its own, in a fresh interpreter: a snippet that needs names from an
  earlier one is not self-contained, and fails.
* A shell block's commands run in order in one temporary directory (a later command may read
  what an earlier one of the same block wrote, e.g. ``nsmooth evaluate`` the agent ``nsmooth
  train`` saved), with ``nsmooth`` and ``python`` from the interpreter running the tests.
* Long commands run at the reduced size :data:`REDUCED` states; set-up steps that CI performs
  itself, or that would change the environment the tests run in, are skipped for the reason
  :data:`SKIPPED` gives.
* Run as the README says, from the repository root, a snippet must not leave files in the
  checkout: every file it wrote into its temporary directory must be one the repository's
  ``.gitignore`` ignores (``results/<plant>/`` is; ``results/rl/<new run>/`` is not).
* A snippet known to fail is listed in :data:`KNOWN_FAILURES` with the failure expected and why
  (a strict xfail for that failure only: any other failure fails the test, and once the README is
  fixed the entry must go).
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
README = ROOT / "README.md"
FENCE = re.compile(r"^```(?P<lang>[\w-]*)[^\n]*\n(?P<body>.*?)^```", flags=re.MULTILINE | re.DOTALL)
SHELL = ("bash", "sh", "shell", "console")

# command prefix -> the options set for the test run (value None: a flag), replacing the README's
# value where it gives one; ("--seeds", "0-1", True): only where the README gives the option
REDUCED: dict[str, list[tuple[str, str | None, bool]]] = {
    # one-second episodes, no figures: the pipeline, not the study (full size: 28-91 s, README)
    "nsmooth compare": [("--episode-seconds", "1", False), ("--no-figures", None, False)],
    # the quick suite's 2 s episodes on one plant and one scenario (full size: ~7 min)
    "nsmooth benchmark": [
        ("--suite", "quick", False),
        ("--plant", "pendulum", False),
        ("--scenarios", "paper", False),
    ],
    # 256 agent steps (one rollout of the YAML's n_envs × n_steps), no periodic evaluation or
    # checkpoints, two seeds where several are asked for (full size: minutes per run)
    "nsmooth train": [
        ("--timesteps", "256", False),
        ("--eval-every", "0", False),
        ("--checkpoint-every", "0", False),
        ("--seeds", "0-1", True),
    ],
    # two episodes per scenario of half a second (full size: 2000 episodes, 145-210 s)
    "nsmooth sweep": [("--episodes", "2", False), ("--episode-seconds", "0.5", False)],
}

# command prefix -> why it does not run here
SKIPPED: dict[str, str] = {
    "pip install": "installs packages: CI installs the dev extra itself (.ci/run), and an install from a "
    "test would change the environment the other tests run in",
    "python3 -m venv": "creates a virtual environment: the test runs in the one the suite runs in",
    ". .venv/bin/activate": "activates that environment (see python3 -m venv)",
    "python -m pytest": "the test suite itself",
}


class ExitCode(AssertionError):
    """A command or snippet exited non-zero (a python snippet that needs an earlier one's names)."""


class WritesIntoCheckout(AssertionError):
    """Run from the repository root, the snippet would leave files the checkout does not ignore."""


# snippet id -> (the failure expected, why); remove the entry when the README is fixed
KNOWN_FAILURES: dict[str, tuple[type[AssertionError], str]] = {}


@dataclass(frozen=True)
class Snippet:
    """One fenced block of README.md."""

    ident: str  # "python 1 (The environments)": language, its count, the section
    lang: str
    body: str


def snippets(text: str) -> list[Snippet]:
    """Every ``python`` and shell fenced block of ``text``, in order."""
    found, counts = [], {}
    for match in FENCE.finditer(text):
        lang = match["lang"].lower()
        if lang not in SHELL + ("python", "py"):
            continue
        kind = "python" if lang in ("python", "py") else "shell"
        counts[kind] = counts.get(kind, 0) + 1
        headings = re.findall(r"^#{2,3} (.+)$", text[: match.start()], flags=re.MULTILINE)
        section = re.sub(r"\s*\(.*$", "", headings[-1]).replace("`", "").strip() if headings else "top"
        found.append(Snippet(f"{kind} {counts[kind]} ({section})", lang, match["body"]))
    return found


def commands(snippet: Snippet) -> list[str]:
    """A shell block's commands: continuation lines joined, a console block's ``$`` lines."""
    joined = re.sub(r"\\\n\s*", " ", snippet.body)
    lines = joined.splitlines()
    if snippet.lang == "console":
        lines = [line[2:] for line in lines if line.startswith("$ ")]
    return [line.strip() for line in lines if line.strip() and not line.strip().startswith("#")]


def _strip_comment(command: str) -> str:
    return re.sub(r"\s+#.*$", "", command)


def reduce(command: str) -> tuple[str | None, list[str]]:
    """``(what runs, notes)``: the command with the skipped ``&&``-parts dropped and the reduced
    options set (None: nothing left to run)."""
    notes, kept = [], []
    for part in (p.strip() for p in _strip_comment(command).split("&&")):
        reason = next((why for prefix, why in SKIPPED.items() if part.startswith(prefix)), None)
        if reason:
            notes.append(f"skipped {part!r}: {reason}")
            continue
        for prefix, options in REDUCED.items():
            if part.startswith(prefix):
                part = _set_options(part, options)
                notes.append(f"reduced to {part!r}")
        kept.append(part)
    return (" && ".join(kept) or None), notes


def _set_options(command: str, options: list[tuple[str, str | None, bool]]) -> str:
    words = shlex.split(command)
    for name, value, only_if_given in options:
        if name in words:
            if value is not None:
                words[words.index(name) + 1] = value
        elif not only_if_given:
            words += [name] if value is None else [name, value]
    return shlex.join(words)


def _git(*args: str, stdin: str | None = None) -> str | None:
    """``git args`` in the checkout, its output; None where git or the checkout is missing."""
    try:
        return subprocess.run(
            ["git", *args], cwd=ROOT, input=stdin, capture_output=True, text=True, check=True, timeout=60
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None


def not_ignored(paths: list[str]) -> list[str] | None:
    """Of ``paths`` (relative to the repository root), those its ``.gitignore`` does not ignore
    (None: no git to ask)."""
    if not paths:
        return []
    if _git("rev-parse", "--is-inside-work-tree") is None:
        return None
    try:  # check-ignore exits 1 when it ignores none of them
        ignored = subprocess.run(
            ["git", "check-ignore", "--no-index", "--stdin"],
            cwd=ROOT,
            input="\n".join(paths) + "\n",
            capture_output=True,
            text=True,
            timeout=60,
        ).stdout.split("\n")
    except (OSError, subprocess.SubprocessError):
        return None
    return sorted(set(paths) - set(ignored))


def _written(cwd: Path) -> list[str]:
    return sorted(
        str(p.relative_to(cwd)) for p in cwd.rglob("*") if p.is_file() and "__pycache__" not in p.parts
    )


def _environment() -> dict[str, str]:
    """This interpreter's ``python`` and ``nsmooth`` first on PATH; the checkout importable."""
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env["MPLBACKEND"] = "Agg"
    return env


SNIPPETS = snippets(README.read_text(encoding="utf-8"))


def test_readme_has_snippets_of_both_kinds():
    kinds = {s.ident.split()[0] for s in SNIPPETS}
    assert kinds == {"python", "shell"}
    assert set(KNOWN_FAILURES) <= {s.ident for s in SNIPPETS}, "a known failure names no snippet"


FRONT_DOOR_BYTES = 15_000
"""README.md's budget: about the median of Gymnasium's, SB3's, safe-control-gym's, gymnax's and
safety-gymnasium's READMEs; everything else is on the docs site."""


def test_readme_is_a_front_door():
    """Within its budget, and its Quickstart is exactly two commands, the second the one
    ``.ci/run`` runs as written."""
    assert README.stat().st_size <= FRONT_DOOR_BYTES, "move a section to the docs site"
    quick = [s for s in SNIPPETS if s.ident.endswith("(Quickstart)")]
    assert len(quick) == 2 and all(len(commands(s)) == 1 for s in quick)
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    assert commands(quick[1])[0] in ci, ".ci/run no longer runs the README's test command"


def test_gitignore_check_tells_ignored_from_kept_paths():
    left = not_ignored(["results/pendulum/table.md", "results/rl/PPO-new-s0/agent.json", "ctrl.npz"])
    if left is None:
        pytest.skip("no git checkout")
    assert left == ["ctrl.npz", "results/rl/PPO-new-s0/agent.json"]


def test_reduction_sets_and_replaces_options():
    run, notes = reduce('python3 -m venv .venv && pip install -e ".[plot]" && nsmooth compare  # main job')
    assert run == "nsmooth compare --episode-seconds 1 --no-figures"
    assert len(notes) == 3
    run, _ = reduce("nsmooth train PPO --env BLFPendulum-v0 --seeds 0-9 --timesteps 60000")
    assert run == (
        "nsmooth train PPO --env BLFPendulum-v0 --seeds 0-1 --timesteps 256 --eval-every 0 "
        "--checkpoint-every 0"
    )
    assert reduce("pip install -e '.[rl]'")[0] is None


def _params() -> list:
    def marks(ident: str) -> list:
        if ident not in KNOWN_FAILURES:
            return []
        expected, reason = KNOWN_FAILURES[ident]
        return [pytest.mark.xfail(raises=expected, reason=reason, strict=True)]

    return [pytest.param(s, id=s.ident, marks=marks(s.ident)) for s in SNIPPETS]


@pytest.mark.parametrize("snippet", _params())
def test_readme_snippet_runs(snippet, tmp_path):
    before = _git("status", "--porcelain", "--untracked-files=all")
    env = _environment()
    if snippet.lang in ("python", "py"):
        runs = [([sys.executable, "-c", snippet.body], "python snippet")]
    else:
        runs = []
        for command in commands(snippet):
            run, notes = reduce(command)
            print(f"{command}\n  " + "\n  ".join(notes or ["run as written"]))
            if run is not None:
                runs.append((["bash", "-c", run], run))
    for argv, label in runs:
        result = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
        if result.returncode != 0:
            raise ExitCode(f"{label} exited {result.returncode}:\n{result.stderr[-4000:]}")
    after = _git("status", "--porcelain", "--untracked-files=all")
    assert after == before, "it wrote into the checkout itself"
    left = not_ignored(_written(tmp_path))
    if left:
        raise WritesIntoCheckout(
            f"run from the repository root it would leave {len(left)} file(s) that "
            f".gitignore does not ignore, e.g. {left[:5]}"
        )
