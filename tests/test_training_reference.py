"""Behaviour pin: very short fixed-seed runs of the PPO agents give what the agents gave before issue 28's
layout change (``tests/data/training_reference.json``, written by ``tests/data/record_training_reference.py``).

Floats (losses, learning rates, returns, evaluations, per-tensor sums) are compared at 1e-5; step counts
and episode lengths exactly (the project's rule across code changes: tolerance for torch's floats, exact
integers). Same code, seed and machine giving the same bits is ``tests/test_shards.py``'s."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
spec = importlib.util.spec_from_file_location(
    "record_training_reference", DATA / "record_training_reference.py"
)
record = importlib.util.module_from_spec(spec)
spec.loader.exec_module(record)
REFERENCE = json.loads((DATA / "training_reference.json").read_text())


def same(got, want, where: str) -> None:
    if isinstance(want, dict):
        assert sorted(got) == sorted(want), where
        for k in want:
            same(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            same(g, w, f"{where}[{i}]")
    elif isinstance(want, float):
        assert got == pytest.approx(want, rel=1e-5, abs=1e-5), where
    else:
        assert got == want, where


def without_digest(summary: dict) -> dict:
    out = dict(summary)
    out.pop("sha256")
    return out


@pytest.mark.parametrize("agent", record.AGENTS)
def test_short_run_matches_the_recorded_one(tmp_path, agent):
    """The default run: every logged float and every weight sum within 1e-5 of the reference, integers
    exactly. The weights' digest is not compared: it pins bits, and the bits of a conv's gradient differ
    between CPUs (this test's reference digest, recorded on one machine, differs on an AMD EPYC with the
    same code) and between update shard counts (``agents/shards.py``)."""
    same(without_digest(record.run(agent, tmp_path / agent)), without_digest(REFERENCE[agent]), agent)


@pytest.mark.parametrize("agent", record.AGENTS)
def test_single_shard_update_matches_the_recorded_one(tmp_path, agent):
    """``--update-shards 1``, the one-thread update the reference was recorded with, within 1e-5 too."""
    got = record.run(agent, tmp_path / agent, ("--update-shards", "1"))
    same(without_digest(got), without_digest(REFERENCE[agent]), agent)
