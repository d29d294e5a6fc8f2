"""The README's Python snippets run as written, and the documents keep their usage first and their size.

The snippets run in order in one namespace, as a reader pastes them into one session (a later snippet may
use a name an earlier one defined), inside a temporary directory, since some save a filter there.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def python_blocks(text: str) -> list[tuple[int, int, str]]:
    """``(first line, last line, code)`` of each ```python block, the lines those of its fences (1-based)."""
    out = []
    for m in re.finditer(r"^```python\n(.*?)^```", text, flags=re.M | re.S):
        first = text.count("\n", 0, m.start()) + 1
        out.append((first, text.count("\n", 0, m.end()) + 1, m.group(1)))
    return out


def test_readme_puts_the_quick_start_and_three_snippets_in_its_first_40_lines():
    lines = README.splitlines()
    assert len(lines) <= 200, (
        f"README.md has {len(lines)} lines; move discussion to RESULTS.md or docs/notes.md"
    )
    head = "\n".join(lines[:40])
    assert "## Quick start" in head and "ruff check . && pytest" in head
    assert "`python agents/ppo_belief.py`" in head  # the main job, with no flags
    early = [b for b in python_blocks(README) if b[1] <= 40]
    assert len(early) >= 3, "the README's first 40 lines must hold three Python snippets"


def test_reproduction_is_a_reference_not_a_diary():
    text = (ROOT / "REPRODUCTION.md").read_text()
    assert len(text.splitlines()) <= 400
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", text), "a date"
    assert not re.search(r"\bcommit [0-9a-f]{7}\b|\bworktree", text), "a commit hash or a worktree"


def test_every_python_snippet_of_the_readme_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__readme__"}
    blocks = python_blocks(README)
    assert blocks
    for first, _, code in blocks:
        exec(compile(code, f"README.md, the snippet at line {first}", "exec"), namespace)
    assert (tmp_path / "my_filter" / "config.json").is_file() and (tmp_path / "my_finetuned").is_dir()
