"""Every command line the docs show still parses: each ``python agents/X.py ...``, ``python -m pkg.mod ...``
and ``python paper_figures/...`` / ``tools/...`` command of README.md, REPRODUCTION.md and BENCHMARKS.md
(```bash blocks and inline code) is run as ``__main__`` with its arguments and tyro's parser wrapped so that
a successful parse stops before any work is done. A renamed or removed flag, or a moved script, fails here.

Commands that use shell variables or placeholders (``$D``, ``<path>``) cannot be parsed as written and are
skipped; the test says how many, and requires that most are checked.
"""

from __future__ import annotations

import re
import runpy
import shlex
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ("README.md", "REPRODUCTION.md", "BENCHMARKS.md")
SCRIPT = re.compile(r"^(agents|analysis|paper_figures|tools|tactile_bayes)/[a-z_]+\.py$")


class Parsed(Exception):
    """Raised in place of running a script once its arguments parsed."""


def doc_commands(text: str) -> tuple[list[list[str]], int]:
    """Commands (token lists) of ```bash blocks (backslash continuations joined) and inline `python ...`
    spans, split at ``;``, ``&&`` and pipes, leading ``VAR=value`` dropped; and how many lines could not be
    tokenised."""
    lines = []
    for block in re.findall(r"^```bash\n(.*?)^```", text, flags=re.M | re.S):
        lines += block.replace("\\\n", " ").splitlines()
    lines += re.findall(r"`(python [^`]+)`", text)
    out, bad = [], 0
    for line in lines:
        lex = shlex.shlex(line, posix=True, punctuation_chars=";&|")
        lex.whitespace_split = True
        try:
            tokens = list(lex)
        except ValueError:
            bad += 1
            continue
        command: list[str] = []
        for tok in [*tokens, ";"]:
            if tok and set(tok) <= set(";&|"):
                while command and re.fullmatch(r"[A-Z_]+=\S*", command[0]):  # OMP_NUM_THREADS=1 python ...
                    command.pop(0)
                if command[:1] == ["python"] and len(command) > 1:
                    out.append(command)
                command = []
            else:
                command.append(tok)
    return out, bad


def target(tokens: list[str]) -> tuple[str, list[str]] | None:
    """``(module, argv)`` of ``python X ...``, or None for what is not one of the package's scripts."""
    if tokens[1] == "-m" and len(tokens) > 2:
        return tokens[2], tokens[3:]
    if SCRIPT.match(tokens[1]):
        return tokens[1].removesuffix(".py").replace("/", "."), tokens[2:]
    return None


def all_commands() -> tuple[list[tuple[str, str, list[str]]], int]:
    found, skipped = [], 0
    for doc in DOCS:
        commands, bad = doc_commands((ROOT / doc).read_text())
        skipped += bad
        for tokens in commands:
            if any("$" in t or "<" in t or "..." in t for t in tokens):
                skipped += 1
                continue
            t = target(tokens)
            if t is not None:
                found.append((doc, *t))
    return found, skipped


COMMANDS, SKIPPED = all_commands()


def test_most_documented_commands_are_checked():
    assert len(COMMANDS) >= 40 and SKIPPED <= len(COMMANDS) // 2, (len(COMMANDS), SKIPPED)


def parse_error(monkeypatch, module: str, argv: list[str]) -> int | None:
    """None where ``python -m module *argv`` parses (the script is stopped right after), else its exit code."""
    import tyro

    real = tyro.cli

    def parse_only(*args, **kwargs):
        real(*args, **kwargs)
        raise Parsed

    with monkeypatch.context() as m:
        m.setattr(tyro, "cli", parse_only)
        m.setattr(sys, "argv", [module, *argv])
        try:
            runpy.run_module(module, run_name="__main__", alter_sys=True)
        except Parsed:
            return None
        except SystemExit as err:
            return err.code
    raise AssertionError(f"{module} ran without parsing its arguments through tyro")


def test_the_check_fails_on_a_flag_that_does_not_exist(monkeypatch, capsys):
    assert parse_error(monkeypatch, "agents.ppo_belief", ["--task", "drawer"]) is None
    assert parse_error(monkeypatch, "agents.ppo_belief", ["--task", "drawer", "--no-such-flag", "1"]) == 2
    capsys.readouterr()


IDS = [f"{d}:{m} {' '.join(a)}"[:90] for d, m, a in COMMANDS]


@pytest.mark.parametrize(("doc", "module", "argv"), COMMANDS, ids=IDS)
def test_a_documented_command_parses(monkeypatch, capsys, doc, module, argv):
    code = parse_error(monkeypatch, module, argv)
    capsys.readouterr()
    assert code is None, f"{doc}: `python -m {module} {' '.join(argv)}` does not parse (exit {code})"
