"""Behaviour pin: very short fixed-seed runs of the PPO agents give what the agents gave before issue 28's
layout change (``tests/data/training_reference.json``, written by ``tests/data/record_training_reference.py``).

Floats (losses, learning rates, returns, evaluations, per-tensor sums) are compared at 1e-5; step counts,
episode lengths and the exported weights' SHA-256 exactly."""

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


@pytest.mark.parametrize("agent", record.AGENTS)
def test_short_run_matches_the_recorded_one(tmp_path, agent):
    same(record.run(agent, tmp_path / agent), REFERENCE[agent], agent)
