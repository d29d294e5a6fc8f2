"""Two training runs' evaluation curves side by side, against transitions and against the wall clock.

    python -m analysis.speed_curve --runs results/experiments/start-margin-16/ppo-belief/s1 \
        results/experiments/speed/ppo-belief-localization-sharded-s1 \
        --labels "one-thread update" "update shards (2)" --out results/experiments/speed/curve.png

Each run folder holds the ``curve.json`` that ``analysis.sweep.write_curve`` writes (periodic evaluation
success against transitions and wall-clock seconds) and its exported ``policy/config.json`` (the final
check). What a speed change must show: the left panel's curves agree (learning per transition is
unchanged), the right panel's are shifted left. Prints, per run, the final check with its standard
error, the wall clock, and the first transition count and wall clock at which the periodic evaluation
reached ``--threshold``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from tactile_bayes.cli import require, run


@dataclass
class Args:
    """Two training runs' evaluation curves against transitions and the wall clock (see the module docstring)."""

    runs: list[Path] = field(default_factory=list)
    """run folders, each with curve.json and policy/config.json"""
    labels: list[str] = field(default_factory=list)
    """one legend label per run (default: the folder names)"""
    out: Path | None = None
    """where the PNG goes (written atomically; None: only the summary)"""
    threshold: float = 0.90
    """the periodic evaluation's success to report the first crossing of"""


def summary(run_dir: Path, threshold: float) -> dict:
    curve = json.loads((run_dir / "curve.json").read_text())
    ev = json.loads((run_dir / "policy" / "config.json").read_text())
    final, n = ev["eval"]["success_rate"], ev["eval"]["episodes"]
    first = next((i for i, v in enumerate(curve["value"]) if v >= threshold), None)
    return {
        "curve": curve,
        "final": final,
        "final_se": math.sqrt(final * (1 - final) / n),
        "episodes": n,
        "wall_min": ev["wall_time_s"] / 60,
        "transitions": ev["global_step"],
        "reached_at": None if first is None else (curve["step"][first], curve["wall_s"][first] / 60),
    }


def plot(rows: list[dict], labels: list[str], out: Path, threshold: float) -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tactile_bayes.atomic import atomic_write

    fig, (ax_t, ax_w) = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for row, label in zip(rows, labels, strict=True):
        c = row["curve"]
        ax_t.plot(c["step"], c["value"], label=label)
        ax_w.plot([w / 60 for w in c["wall_s"]], c["value"], label=label)
    for ax, xlabel in ((ax_t, "transitions"), (ax_w, "wall clock (min)")):
        ax.axhline(threshold, color="grey", lw=0.8, ls=":")
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    ax_t.set_ylabel("periodic evaluation success")
    ax_w.legend(loc="lower right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    atomic_write(out, buf.getvalue())


def main(args: Args) -> int:
    require(len(args.runs) >= 1, "--runs: expected at least one run folder")
    labels = args.labels or [p.name for p in args.runs]
    require(len(labels) == len(args.runs), f"--labels: expected {len(args.runs)} labels, got {len(labels)}")
    for p in args.runs:
        require((p / "curve.json").is_file() and (p / "policy" / "config.json").is_file(),
                f"--runs: {p} has no curve.json and policy/config.json (write the curve with "
                "analysis.sweep.write_curve)")  # fmt: skip
    rows = [summary(p, args.threshold) for p in args.runs]
    for row, label in zip(rows, labels, strict=True):
        reached = row["reached_at"]
        when = "never" if reached is None else f"at {reached[0]:,} transitions, {reached[1]:.1f} min"
        print(f"{label}: final {row['final']:.3f} +- {row['final_se']:.3f} ({row['episodes']} episodes) "
              f"after {row['transitions']:,} transitions in {row['wall_min']:.1f} min; {args.threshold} "
              f"reached {when}")  # fmt: skip
    if args.out is not None:
        plot(rows, labels, args.out, args.threshold)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main, Args, prog="python -m analysis.speed_curve"))
