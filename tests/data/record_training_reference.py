"""Record what three very short, fixed-seed PPO runs give, so a refactor of ``agents/`` can be checked.

``training_reference.json`` was written by this script run against the tree before issue 28's layout
change::

    PYTHONPATH=<tree> python tests/data/record_training_reference.py --out tests/data/training_reference.json

Each run is a documented command line (``python agents/<agent>.py ...``, through the module's
``main(argv)``): two updates of 2 sub-environments x 8 steps on localisation with the shipped filter,
an evaluation after the first update and the final one. Stored per agent: every TensorBoard scalar but
the timings (losses, learning rate, episode ends, evaluations) as ``[step, value]`` lists, the summary's
step count and success rates, the exported policy's weights digest, and per tensor its sum and sum of
absolute values. ``tests/test_training_reference.py`` compares a new run with it (floats at 1e-5,
integers and digests exactly).
"""

from __future__ import annotations

import argparse
import importlib
import json
import tempfile
from pathlib import Path

ARGV = (
    "--task localization --total-timesteps 32 --num-envs 2 --num-steps 8 --num-minibatches 2 "
    "--update-epochs 2 --checkpoint-every 1 --eval-every 1 --eval-episodes 2 --final-eval-episodes 2 "
    "--max-steps 6 --start-margin 0 --seed 5 --no-progress --bootstrap-truncation"
).split()  # recorded when bootstrapping the horizon was the default: pinned to that computation
AGENTS = ("ppo_belief", "ppo_gru", "ppo_predict")
TIMINGS = ("charts/SPS",)


def scalars(run_dir: Path) -> dict[str, list]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {
        tag: [[e.step, float(e.value)] for e in acc.Scalars(tag)]
        for tag in sorted(acc.Tags()["scalars"])
        if tag not in TIMINGS
    }


def run(agent: str, out_dir: Path, extra: tuple[str, ...] = ()) -> dict:
    """One agent's short run in ``out_dir`` (``extra``: flags after ``ARGV``), summarised as the reference
    stores it."""
    from safetensors.torch import load_file

    module = importlib.import_module(f"agents.{agent}")
    summary = module.main([*ARGV, *extra, "--output-dir", str(out_dir)])
    config = json.loads((out_dir / "policy" / "config.json").read_text())
    weights = load_file(out_dir / "policy" / "model.safetensors")
    return {
        "argv": ARGV,
        "global_step": summary["global_step"],
        "success_rate": summary["success_rate"],
        "random_success_rate": summary["random_success_rate"],
        "sha256": config["sha256"],
        "eval": config["eval"],
        "tensors": {
            k: [float(v.double().sum()), float(v.double().abs().sum())] for k, v in sorted(weights.items())
        },
        "scalars": scalars(out_dir),
    }


def main() -> None:
    from tactile_bayes.atomic import atomic_write

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("training_reference.json"))
    out = parser.parse_args().out
    with tempfile.TemporaryDirectory() as tmp:
        reference = {agent: run(agent, Path(tmp) / agent) for agent in AGENTS}
    text = json.dumps(reference, indent=1, sort_keys=True) + "\n"
    json.loads(text)
    atomic_write(out, text.encode())
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
