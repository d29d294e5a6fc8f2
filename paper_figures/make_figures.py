"""Regenerate the figures and tables of paper_figures/ from committed results and shipped weights.

    python -m paper_figures.make_figures

* ``belief_sequence.png`` — the paper's Fig. 4: the shipped learned filter's belief over the depth image
  collapsing as contacts accumulate, on one recorded walk of ``TactileLocalization-v0``'s simulator.
* ``filter_success_curves.png`` — success (MAP within L1 <= 1) after each action, every filter, every
  scene, from ``results/filters/filters_<scene>.json`` (written by ``analysis.filter_eval``).
* ``filter_results.md`` — the results table of those files.
* ``training_curves.png`` — training / validation NLL of the learned models from their TensorBoard logs
  under ``results/training/<model>/tb`` (skipped when the logs are absent).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from tactile_bayes.cli import require, run

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SCENES = ("uncluttered", "cluttered", "mesh")
COLORS = {
    "learned-factorized": "C0",
    "learned-unet": "C1",
    "particle": "C2",
    "kalman": "C3",
    "ukf": "C4",
    "oracle": "k",
    "uniform": "0.6",
}


@dataclasses.dataclass
class Args:
    results: Path = ROOT / "results" / "filters"
    """directory with filters_<scene>.json and oracle_<scene>.json"""
    runs: Path = ROOT / "results" / "training"
    """directory with <model>/tb TensorBoard logs (copied from runs/<model>/tb after training)"""
    out: Path = HERE
    """where to write the figures"""
    filter: str = "tabletop"
    """filter for the belief sequence: a shipped name or a pretrained directory"""
    seed: int = 100_004
    """walk seed of the belief-sequence episode (100004 is one that localises, 100003 one that does not; the
    success rate of random walks is in filter_results.md)"""
    scene: str = "uncluttered"
    """scene of the belief-sequence episode"""


def belief_sequence(args: Args) -> Path:
    import torch

    import tactile_bayes as tb
    from analysis.filter_eval import load_filter
    from analysis.walks import generate_walks

    rec = next(generate_walks(args.scene, 1, args.seed))
    filt = load_filter(args.filter)
    shown = [0, 5, 10, 20, 40, 80, 120, 160]
    beliefs, truths, ests, titles = [], [], [], []
    with torch.inference_mode():
        filt.reset(torch.from_numpy(rec["depth"])[None])
        for k in range(len(rec["actions"]) + 1):
            if k in shown:
                beliefs.append(filt.belief[0].numpy().copy())
                truths.append(rec["pixels"][k])
                ests.append(filt.map_estimate()[0].numpy())
                titles.append(f"move {k}, H = {filt.entropy()[0]:.2f} nats")
            if k < len(rec["actions"]):
                filt.step(torch.from_numpy(rec["tactile"][k])[None], torch.tensor([int(rec["actions"][k])]))
    path = args.out / "belief_sequence.png"
    tb.plotting.plot_belief_sequence(
        np.stack(beliefs),
        rec["depth"],
        np.stack(truths),
        np.stack(ests),
        titles=titles,
        ncols=4,
        path=path,
        suptitle=f"Learned filter '{args.filter}', {args.scene} scene, walk seed {args.seed} "
        "(green: true pixel and path, cyan: MAP)",
    )
    return path


def _load_results(args: Args) -> dict[str, dict]:
    out = {}
    for s in SCENES:
        p = args.results / f"filters_{s}.json"
        if p.exists():
            out[s] = json.loads(p.read_text())
    return out


def _load_oracle(args: Args) -> dict[str, dict]:
    out = {}
    for s in SCENES:
        p = args.results / f"oracle_{s}.json"
        if p.exists():
            out[s] = json.loads(p.read_text())
    return out


def results_table(res: dict[str, dict], args: Args, oracle: dict[str, dict] | None = None) -> Path:
    lines = [
        "| filter | " + " | ".join(f"{s} success | {s} L1 | {s} NLL" for s in res) + " | update ms (B) |",
        "|---|" + "---|---|---|" * len(res) + "---|",
    ]
    names = list(next(iter(res.values()))["filters"])
    for n in names:
        cells = []
        for s in res:
            r = res[s]["filters"].get(n)
            cells.append(
                "— | — | —" if r is None else f"{r['success']:.3f} | {r['l1_error']:.2f} | {r['nll']:.2f}"
            )
        any_r = next(res[s]["filters"][n] for s in res if n in res[s]["filters"])
        lines.append(
            f"| {n} | " + " | ".join(cells) + f" | {any_r['update_ms']:.3f} ({any_r['update_batch']}) |"
        )
    cmds = "\n".join(f"- `{res[s]['command']}` ({res[s]['episodes']} episodes)" for s in res)
    text = (
        "# Filters on random walks (32 actions = 160 pixel moves)\n\n"
        + "\n".join(lines)
        + "\n\nsuccess: MAP within L1 <= 1 after the last move; NLL in nats (capped at 50); update ms: "
        "one batched step (predict + update) for B walks, on a shared 2-core CPU.\n\n" + cmds + "\n"
    )
    if oracle:
        n = {s: oracle[s]["episodes"] for s in oracle}
        olines = [
            "| filter | " + " | ".join(f"{s} success | {s} NLL" for s in oracle) + " |",
            "|---|" + "---|---|" * len(oracle),
        ]
        for name in ("oracle", "learned-factorized"):
            cells = [
                f"{oracle[s]['filters'][name]['success']:.3f} | {oracle[s]['filters'][name]['nll']:.2f}"
                for s in oracle
            ]
            olines.append(f"| {name} | " + " | ".join(cells) + " |")
        text += (
            "\n## Against the simulator oracle (the first walks of the same seeds: "
            + ", ".join(f"{s} {k}" for s, k in n.items())
            + ")\n\n"
            + "\n".join(olines)
            + "\n\n"
            + "\n".join(f"- `{oracle[s]['command']}`" for s in oracle)
            + "\n"
        )
    path = args.out / "filter_results.md"
    path.write_text(text)
    return path


def success_curves(res: dict[str, dict], args: Args) -> Path:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(res), figsize=(4.2 * len(res), 3.4), sharey=True, squeeze=False)
    for ax, (scene, r) in zip(axes[0], res.items(), strict=True):
        for name, f in r["filters"].items():
            ax.plot(
                np.arange(len(f["success_curve"])),
                f["success_curve"],
                label=name,
                color=COLORS.get(name),
                lw=1.8 if name.startswith("learned") else 1.2,
                ls="--" if name == "oracle" else "-",
            )
        ax.set_title(f"{scene} ({r['episodes']} walks)")
        ax.set_xlabel("actions (5 pixel moves each)")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("success (MAP within 1 px)")
    axes[0, -1].legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    path = args.out / "filter_success_curves.png"
    fig.savefig(path, dpi=130)
    return path


def training_curves(args: Args) -> Path | None:
    try:
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    except ImportError:  # pragma: no cover
        return None
    import matplotlib.pyplot as plt

    runs = [d for d in ("factorized", "unet") if (args.runs / d / "tb").is_dir()]
    if not runs:
        return None
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for i, name in enumerate(runs):
        acc = EventAccumulator(str(args.runs / name / "tb"))
        acc.Reload()
        tags = acc.Tags()["scalars"]
        if "train/obs_nll" in tags:
            ev = acc.Scalars("train/obs_nll")
            steps, vals = np.array([e.step for e in ev]), np.array([e.value for e in ev])
            k = max(1, len(vals) // 50)
            smooth = np.convolve(vals, np.ones(k) / k, mode="valid")
            ax.plot(steps[k - 1 :], smooth, color=f"C{i}", alpha=0.5, label=f"{name} train")
        if "val/nll" in tags:
            ev = acc.Scalars("val/nll")
            ax.plot([e.step for e in ev], [e.value for e in ev], "o-", color=f"C{i}", label=f"{name} val")
    ax.axhline(np.log(64 * 64), color="0.5", ls=":", label="uniform log(64²)")
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("per-move NLL of the true pixel (nats)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = args.out / "training_curves.png"
    fig.savefig(path, dpi=130)
    return path


def main(args: Args) -> None:
    require(args.scene in SCENES, f"--scene: unknown scene {args.scene!r}; expected one of {list(SCENES)}")
    require(not args.out.exists() or args.out.is_dir(), f"--out: {args.out} exists and is not a directory")
    args.out.mkdir(parents=True, exist_ok=True)
    res = _load_results(args)
    made = [belief_sequence(args)]
    if res:
        made += [results_table(res, args, _load_oracle(args)), success_curves(res, args)]
    made.append(training_curves(args))
    for p in made:
        if p is not None:
            print(f"wrote {p.relative_to(ROOT) if p.is_relative_to(ROOT) else p}")


if __name__ == "__main__":
    run(main, Args, prog="python -m paper_figures.make_figures")
