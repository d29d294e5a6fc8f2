"""Regenerate the paper's tables and figures from the results trees of ``analysis.sweep``.

    python paper_figures/make_all.py                 # from the committed results (a few minutes at most)
    python paper_figures/make_all.py --run           # first run the missing jobs through the sweep
    python paper_figures/make_all.py --run --sweep-args="--total-timesteps 100000 --episodes 2000"
    python paper_figures/make_all.py --run --sweep-args="--dry-run"   # list the plan's jobs, run none

Two trees: ``--results`` (``results/sweep-margin16``), the tabletop default, where the hand starts 16 px
inside the image (``start_margin=16``); and ``--whole-image-results`` (``results/sweep``), the
whole-image variant (``start_margin=0``) and the drawer, which has no start margin. A tabletop evaluation
in a tree at another margin than the tree's is an error.

Writes into ``paper_figures/``:

* ``table1.md`` (active localisation), ``table2.md`` (navigation, with mean episode lengths),
  ``table3.md`` (PPO-Belief under transition and observation noise), from the default tree, and
  ``table_drawer.md`` (opening rates; an agent's drawer rows from the default tree where it has them,
  else from the whole-image tree): the paper's number beside ours in every cell, mean episodic reward
  x 100 +- standard error. A cell with no result says "not run". Tables I and II end with PPO-Belief's
  success minus PPO-GRU's and PPO-Predict's over training seeds, with a 95 % stratified-bootstrap CI.
* ``table1_whole_image.md``, ``table2_whole_image.md``, ``table3_whole_image.md``: the same tables on the
  whole image, from the whole-image tree.
* ``fig3_training.png``: evaluation success against environment steps and against wall-clock, per agent
  and task (mean over training seeds, 95 % bootstrap band over seeds), and the final success (each
  seed's uncluttered evaluation, the tables' episodes) as the interquartile mean with
  stratified-bootstrap 95 % CIs (``rliable``) where an agent has >= 2 seeds; the default tree's (the
  drawer's as in its table).
* ``fig4_belief_sequence.png``: one PPO-Belief episode per task (localisation, navigation), the belief
  over the depth image at each step, the true and estimated pixels and the trajectory.
* ``table_boundary.md``: PPO-Belief localisation on the whole image per training seed under the shipped
  belief boundary ("stay", the whole-image tree's evaluations) and under ``--belief-boundary exit`` (the
  experiment's evaluations in ``results/experiments/belief-boundary-exit/s<seed>/eval_<scene>.json``),
  with the paired differences.
* ``SUMMARY.md``: what was found, the paper's claimed orderings checked against our standard errors.

and ``RESULTS.md`` at the top of the repository (``--results-md``): the findings that matter, the tables
at the tabletop default, the blind-search bound of both start variants (``results/blind_search/``), the
contact summary (``results/contact/``), the whole-image tables and the filters on random walks
(``results/filters/``), every number read from those JSONs.

Where a cell holds several training seeds, ours is the mean of the seeds' means and its standard
error ``sqrt(sum se_i^2) / k`` (the episodes' sampling error of that mean for these k policies).
Policies trained by the sweep are preferred; the shipped ones are used where no seed was trained.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import math
import os
import shlex
import sys
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

if __package__ in (None, ""):  # run as `python paper_figures/make_all.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from analysis import sweep  # noqa: E402
from tactile_bayes import cli  # noqa: E402
from tactile_bayes.atomic import atomic_write  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
AGENT_LABELS = {
    "ppo-belief": "PPO-Belief",
    "ppo-predict": "PPO-Predict",
    "ppo-gru": "PPO-GRU",
    "random-belief": "Random-Belief",
}
DRAWER_LABELS = {**AGENT_LABELS, "scripted": "Scripted (knows the displacement)"}
LOCALIZATION_LABELS = {**AGENT_LABELS, "scripted": "Scripted (knows its position, touches on purpose)"}
NAVIGATION_LABELS = {**AGENT_LABELS, "greedy-belief": "Greedy-Belief (hand-written, no learning)"}
COLORS = {"ppo-belief": "C0", "ppo-predict": "C1", "ppo-gru": "C2", "random-belief": "0.5"}
SCENES = sweep.SCENES
TRANSITION_NOISES = (0.01, 0.05, 0.1, 0.2)
OBSERVATION_NOISES = (0.05, 0.1, 0.2, 0.5)

# The paper's values, (mean x 100, s.e.), as read in /work/shared/reference/facts.md.
PAPER_REWARD = {
    ("localization", "ppo-belief"): {
        "uncluttered": (95.13, 0.21),
        "cluttered": (91.86, 0.27),
        "mesh": (86.02, 0.34),
    },
    ("localization", "ppo-gru"): {
        "uncluttered": (85.65, 0.35),
        "cluttered": (80.44, 0.39),
        "mesh": (76.20, 0.42),
    },
    ("navigation", "ppo-belief"): {
        "uncluttered": (88.95, 0.31),
        "cluttered": (89.59, 0.30),
        "mesh": (86.77, 0.33),
    },
    ("navigation", "ppo-gru"): {
        "uncluttered": (76.44, 0.42),
        "cluttered": (75.23, 0.43),
        "mesh": (73.81, 0.28),
    },
}
PAPER_LENGTH = {"uncluttered": 9.82, "cluttered": 8.81, "mesh": 10.41}  # PPO-Belief, navigation
PAPER_NOISE = {
    ("localization", "tn", 0.01): (93.54, 0.24), ("navigation", "tn", 0.01): (85.57, 0.35),
    ("localization", "tn", 0.05): (86.93, 0.33), ("navigation", "tn", 0.05): (76.69, 0.42),
    ("localization", "tn", 0.1): (78.25, 0.41), ("navigation", "tn", 0.1): (64.06, 0.47),
    ("localization", "tn", 0.2): (60.72, 0.48), ("navigation", "tn", 0.2): (43.49, 0.49),
    ("localization", "on", 0.05): (94.38, 0.23), ("navigation", "on", 0.05): (86.78, 0.33),
}  # fmt: skip
NOT_LEGIBLE = "not legible in the paper"
WHOLE = "whole image"  # the second variant: starts anywhere on the image (start_margin=0)
MARGIN = 16  # the tabletop tasks' default start margin
DEFAULT = f"tabletop default: starts {MARGIN} px inside the image"
DIFF_OTHERS = ("ppo-gru", "ppo-predict")  # the agents PPO-Belief's success is compared with over seeds
BOOTSTRAP_REPS = 2000


# The jobs of `--run`: Tables I-II and Fig. 3 (3 seeds), Table III (seed 1), the drawer table, with the
# budgets of the committed results (REPRODUCTION.md), so that a missing seed is trained like the others.
# Its tabletop jobs run at both start margins (run_plan), each into its own tree; --sweep-args come last
# and override them.
def training_budget(total_timesteps: int) -> list[str]:
    return ["--total-timesteps", str(total_timesteps), "--eval-every", "50", "--eval-episodes", "64",
            "--final-eval-episodes", "500"]  # fmt: skip


TABLETOP_BUDGET, DRAWER_BUDGET = training_budget(1_000_000), training_budget(250_000)
PLAN = [
    ["--agents", "ppo-belief", "ppo-predict", "ppo-gru", "--tasks", "localization", "navigation",
     "--seeds", "1", "2", "3", "--scenes", *SCENES, *TABLETOP_BUDGET, "--episodes", "10000"],
    ["--agents", "random-belief", "--tasks", "localization", "navigation", "drawer", "--scenes", *SCENES,
     "--episodes", "2000"],
    ["--agents", "greedy-belief", "--tasks", "navigation", "--scenes", *SCENES, "--episodes", "2000"],
    ["--agents", "ppo-belief", "--tasks", "localization", "navigation", "--seeds", "1", *TABLETOP_BUDGET,
     "--transition-noise", *map(str, TRANSITION_NOISES), "--observation-noise", *map(str, OBSERVATION_NOISES),
     "--episodes", "2000"],
    ["--agents", "ppo-belief", "ppo-predict", "ppo-gru", "--tasks", "drawer", "--seeds", "1", "2", "3",
     *DRAWER_BUDGET, "--episodes", "10000"],
    ["--agents", "scripted", "--tasks", "localization", "drawer", "--scenes", *SCENES, "--episodes", "2000"],
]  # fmt: skip


def tabletop_entry(entry: list[str]) -> list[str] | None:
    """A plan entry with its ``--tasks`` less the drawer; None when the drawer was all it ran."""
    i = entry.index("--tasks") + 1
    j = next((k for k in range(i, len(entry)) if entry[k].startswith("--")), len(entry))
    tasks = [t for t in entry[i:j] if t != "drawer"]
    return [*entry[:i], *tasks, *entry[j:]] if tasks else None


def seeds_share_episodes(entry: list[str]) -> list[str]:
    """At the default, a 3-seed entry's 10,000 evaluation episodes are the cell's, 3,334 per seed (10,002
    in all): the paper's 10,000 per scenario at a third of the machine time of 10,000 per seed."""
    i = entry.index("--episodes") + 1
    if "--seeds" not in entry or entry[i] != "10000":
        return entry
    j = entry.index("--seeds") + 1
    k = next((n for n in range(j, len(entry)) if entry[n].startswith("--")), len(entry))
    return [*entry[:i], str(math.ceil(10_000 / (k - j))), *entry[i + 1 :]]


def run_plan(default_tree: Path, whole_image_tree: Path, sweep_args: str = "") -> list[list[str]]:
    """The sweep calls of ``--run``, in order: the plan's tabletop jobs at the default start margin into
    ``default_tree``, then the whole plan, its tabletop jobs on the whole image and the drawer's, into
    ``whole_image_tree``; ``sweep_args`` last in each."""
    extra = shlex.split(sweep_args)
    default = [[*seeds_share_episodes(e), "--start-margin", str(MARGIN), "--results", str(default_tree), *extra]
               for e in map(tabletop_entry, PLAN) if e is not None]  # fmt: skip
    # the drawer has no start margin (the sweep ignores the flag there): its jobs share the whole plan's call
    # the whole image's runs (and the drawer's) were all trained with the horizon bootstrapped
    whole = [[*e, "--start-margin", "0", "--bootstrap-truncation", "--results", str(whole_image_tree), *extra]
             for e in PLAN]  # fmt: skip
    return default + whole


# ---------------------------------------------------------------------------------------------------
# Reading the results trees


@dataclasses.dataclass(frozen=True)
class Variant:
    """One start variant of the tabletop tasks and the results tree its runs went into."""

    name: str  # as the tables' titles say it
    margin: int
    tree: Path

    @property
    def heading(self) -> str:
        return f"{self.name} (`{shown_path(self.tree)}`)"


class MarginMismatch(cli.UserError, ValueError):
    """A tabletop evaluation or curve in a results tree at another start margin than the tree's."""


def check_margin(data: dict, path: Path, margin: int | None) -> None:
    """Raise :class:`MarginMismatch` unless ``data`` (an evaluation or a curve) was made at ``margin``, the
    margin of the tree it is in; None, and the drawer (no margin), check nothing."""
    recorded = sweep.recorded_margin(data, data.get("task", ""))
    if margin is not None and recorded is not None and recorded != margin:
        raise MarginMismatch(
            f"{path}: made at start margin {recorded}, in a tree of start margin {margin} (expected "
            f"{margin}): move it into the tree of its margin"
        )


def load_evals(results: Path, margin: int | None = None) -> list[dict]:
    """Every evaluation JSON of the tree, with ``policy`` (its directory: s<seed>, shipped, random); with
    ``margin``, a tabletop evaluation at another start margin raises :class:`MarginMismatch`."""
    out = []
    for p in sorted(Path(results).glob("eval/*/*/*/*.json")):
        data = sweep.load_json(p)
        if data is not None and "mean_reward" in data:
            check_margin(data, p, margin)
            out.append({**data, "policy": p.parent.name})
    return out


def tabletop(rows: list[dict]) -> list[dict]:
    """The evaluations or curves of the tabletop tasks (every task but the drawer)."""
    return [r for r in rows if r["task"] != "drawer"]


def drawer_rows(default_rows: list[dict], whole_rows: list[dict]) -> list[dict]:
    """The drawer's evaluations or curves: an agent's from the default tree where it has any there, else
    from the whole-image tree, where the plan runs the drawer (it has no start margin)."""
    here = [r for r in default_rows if r["task"] == "drawer"]
    agents = {r["agent"] for r in here}
    return here + [r for r in whole_rows if r["task"] == "drawer" and r["agent"] not in agents]


def default_evals(evals: list[dict], whole_evals: list[dict]) -> list[dict]:
    """The evaluations behind the default's tables, orderings and Fig. 3: the default tree's tabletop ones
    and the drawer's (:func:`drawer_rows`)."""
    return [*tabletop(evals), *drawer_rows(evals, whole_evals)]


def cell(evals, agent, task, scene="uncluttered", tn=0.0, on=0.0, key="mean_reward"):
    """``(mean, se, n_episodes, k_policies)`` of one table cell, or None when nothing was run."""
    rows = [
        e for e in evals
        if (e["agent"], e["task"], e["scene"]) == (agent, task, scene)
        and math.isclose(e["transition_noise"], tn) and math.isclose(e["observation_noise"], on)
    ]  # fmt: skip
    seeded = [e for e in rows if e["policy"][1:].isdigit()]  # s<seed>: trained by the sweep
    return combine(seeded or rows, key)


def combine(rows: list[dict], key: str = "mean_reward"):
    """``(mean, se, n_episodes, k_policies)`` of several evaluations of one cell (the mean of their means),
    or None for no evaluation."""
    se_key = {"mean_reward": "reward_se", "mean_length": "length_se", "success_rate": None}[key]
    if not rows:
        return None
    means = [float(e[key]) for e in rows]
    if se_key is None:  # a rate: binomial standard error
        ses = [math.sqrt(m * (1 - m) / e["episodes"]) if e["episodes"] > 1 else None
               for m, e in zip(means, rows, strict=True)]  # fmt: skip
    else:
        ses = [e.get(se_key) for e in rows]
    k = len(rows)
    se = None if any(s is None for s in ses) else math.sqrt(sum(s * s for s in ses)) / k
    return float(np.mean(means)), se, sum(int(e["episodes"]) for e in rows), k


def plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def fmt(value_se, digits=2) -> str:
    if value_se is None:
        return "—"
    m, se = value_se[0], value_se[1]
    return f"{m:.{digits}f}" if se is None else f"{m:.{digits}f} ± {se:.{digits}f}"


def fmt_ours(c, digits=2) -> str:
    if c is None:
        return "not run"
    m, se, n, k = c
    extra = f"n={n}" + (f", {k} seeds" if k > 1 else "")
    return f"{fmt((m, se), digits)} ({extra})"


# ---------------------------------------------------------------------------------------------------
# Tables


def md_table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def reward_table(evals, task: str, title: str, labels=AGENT_LABELS) -> str:
    header = ["agent"] + [f"{s} {who}" for s in SCENES for who in ("(paper)", "(ours)")]
    rows = []
    for agent, label in labels.items():
        paper = PAPER_REWARD.get((task, agent), {})
        row = [label]
        for s in SCENES:
            row += [
                fmt(paper.get(s)) if paper else "— (not tabulated)",
                fmt_ours(cell(evals, agent, task, s)),
            ]
        rows.append(row)
    text = (
        f"# {title}\n\nMean episodic reward x 100 ± standard error; trained on uncluttered scenes only.\n\n"
    )
    return text + md_table(header, rows)


def table1(evals, variant: Variant, diffs: dict | None = None) -> str:
    """Table I of ``variant``; with ``diffs`` (:func:`success_differences`), its localisation rows after it."""
    title = f"Table I: active localisation, {variant.heading}"
    text = reward_table(evals, "localization", title, LOCALIZATION_LABELS) + (
        "\nScripted is a reference, not one of the paper's agents: it reads its true start pixel and the "
        "scene, and plays a plan that sweeps the fingertips across the objects, east-west then north-south "
        "(`agents/scripted.py`). Success is still the belief filter's, so the row is how well the filter "
        "localises once the hand touches on purpose; an agent must first find the objects without knowing "
        "where it is.\n"
    )
    return text if diffs is None else text + "\n" + difference_section(diffs, ("localization",))


def table2(evals, variant: Variant, diffs: dict | None = None) -> str:
    """Table II of ``variant`` and its episode lengths; with ``diffs``, its navigation rows after them."""
    text = reward_table(evals, "navigation", f"Table II: navigation, {variant.heading}", NAVIGATION_LABELS)
    text += (
        "\nGreedy-Belief is a reference, not one of the paper's agents: at each step it takes the belief's "
        "argmax as the hand's position and moves straight towards the goal (`agents/greedy_belief.py`).\n"
    )
    header = ["agent"] + [f"{s} {who}" for s in SCENES for who in ("(paper)", "(ours)")]
    rows = []
    for agent, label in NAVIGATION_LABELS.items():
        row = [label]
        for s in SCENES:
            paper = f"{PAPER_LENGTH[s]:.2f}" if agent == "ppo-belief" else "— (not tabulated)"
            row += [paper, fmt_ours(cell(evals, agent, "navigation", s, key="mean_length"))]
        rows.append(row)
    text += "\n## Mean episode length (actions)\n\n" + md_table(header, rows)
    return text if diffs is None else text + "\n" + difference_section(diffs, ("navigation",))


def table3(evals, variant: Variant) -> str:
    header = [
        "noise",
        "localisation (paper)",
        "localisation (ours)",
        "navigation (paper)",
        "navigation (ours)",
    ]
    rows = []
    for kind, levels, label in (("tn", TRANSITION_NOISES, "n_t"), ("on", OBSERVATION_NOISES, "sigma")):
        for x in levels:
            tn, on = (x, 0.0) if kind == "tn" else (0.0, x)
            row = [f"{label} = {x:g}"]
            for task in ("localization", "navigation"):
                paper = PAPER_NOISE.get((task, kind, x))
                ours = cell(evals, "ppo-belief", task, "uncluttered", tn, on)
                row += [fmt(paper) if paper else NOT_LEGIBLE, fmt_ours(ours)]
            rows.append(row)
    return (
        f"# Table III: PPO-Belief under noise, {variant.heading}\n\n"
        "Mean episodic reward x 100 ± standard error on uncluttered scenes. The policy and the filter were "
        "trained without noise and only evaluated under it: the table measures robustness to noise the "
        "agent never saw.\n\n" + md_table(header, rows)
    )


def table_drawer(evals, trees: Sequence[Path] = ()) -> str:
    """The drawer's opening rates; ``trees``: the default tree and the whole-image tree it was read from."""
    rows, kinds = [], set()
    for agent, label in DRAWER_LABELS.items():
        c = cell(evals, agent, "drawer", key="success_rate")
        rows.append([label, fmt_ours(c, 3)])
        for e in evals:
            if e["agent"] == agent and e["task"] == "drawer":
                kinds |= set(e.get("success_by_handle", {}))
    text = (
        f"# Drawer opening{drawer_source(trees)}\n\n"
        "Opening rate ± binomial standard error (the paper gives no drawer table). The "
        "scripted reference reads the true displacement and moves straight to the handle: the rate an "
        "agent that localised the handle perfectly could reach.\n\n"
    )
    text += md_table(["agent", "opening rate (ours)"], rows)
    if not kinds:
        return text + (
            "\nPer handle type: not available: the evaluation JSONs have no `success_by_handle` breakdown.\n"
        )
    header = ["agent"] + sorted(kinds)
    hrows = []
    for agent, label in DRAWER_LABELS.items():
        per = [e.get("success_by_handle", {}) for e in evals if e["agent"] == agent and e["task"] == "drawer"]
        row = [label]
        for kind in sorted(kinds):
            n = sum(p[kind]["episodes"] for p in per if kind in p)
            hits = sum(p[kind]["success_rate"] * p[kind]["episodes"] for p in per if kind in p)
            p = hits / n if n else 0.0
            row.append("not run" if n == 0 else f"{p:.3f} ± {math.sqrt(p * (1 - p) / n):.3f} (n={n})")
        hrows.append(row)
    return text + "\n## Per handle type\n\n" + md_table(header, hrows)


def drawer_source(trees: Sequence[Path]) -> str:
    """Where the drawer table's rows come from, for its title (:func:`drawer_rows`)."""
    if not trees:
        return ""
    shown = [f"`{shown_path(t)}`" for t in trees]
    if len(shown) == 1:
        return f", no start margin ({shown[0]})"
    return f", no start margin ({shown[-1]}; {shown[0]} for an agent evaluated there)"


def load_boundary_evals(experiments: Path) -> dict[int, dict[str, dict]]:
    """``{seed: {scene: evaluation}}`` of the belief-boundary experiment's "exit" seeds."""
    out: dict[int, dict[str, dict]] = {}
    for p in sorted(Path(experiments).glob("belief-boundary-exit/s*/eval_*.json")):
        data = sweep.load_json(p)
        seed = p.parent.name[1:]
        if data is not None and "mean_reward" in data and seed.isdigit():
            out.setdefault(int(seed), {})[p.stem.removeprefix("eval_")] = data
    return out


def table_boundary(evals, exit_evals: dict[int, dict[str, dict]], variant: Variant) -> str:
    """Per seed, PPO-Belief localisation's mean reward under "stay" and "exit" and their difference (its
    standard error from the two cells' episodes); then the means over the seeds that have both."""
    header = ["seed", *(f"{s} {rule}" for s in SCENES for rule in ('"stay"', '"exit"', "exit − stay"))]
    rows, diffs = [], {s: [] for s in SCENES}
    for seed in sorted(exit_evals):
        row = [str(seed)]
        for scene in SCENES:
            # this seed's noise-free "stay" cell, as every table reads one
            st = cell([e for e in evals if e["policy"] == f"s{seed}"], "ppo-belief", "localization", scene)
            ex = exit_evals[seed].get(scene)
            row += [fmt(st[:2]) if st else "not run",
                    fmt((ex["mean_reward"], ex["reward_se"])) if ex else "not run"]  # fmt: skip
            if st and ex:
                d = ex["mean_reward"] - st[0]
                diffs[scene].append(d)
                row.append(f"{d:+.2f} ± {math.hypot(ex['reward_se'], st[1]):.2f}")
            else:
                row.append("—")
        rows.append(row)
    mean_row = ["mean"]
    for scene in SCENES:
        d = diffs[scene]
        mean_row += ["", "", f"{np.mean(d):+.2f} over {plural(len(d), 'seed')}" if d else "—"]
    text = (
        '# The belief\'s boundary rule: PPO-Belief localisation trained under "stay" and under "exit", '
        f"{variant.heading}\n\n"
        "Mean episodic reward x 100 ± standard error per training seed (the tables' budget and evaluation "
        'episodes); "stay" is the shipped rule (the sweep\'s evaluations), "exit" the experiment of '
        "REPRODUCTION.md. A difference's standard error is the two cells' episodes' only: it does not "
        "count the spread between training seeds, which the seeds' own differences show.\n\n"
    )
    return text + md_table(header, [*rows, mean_row]) if rows else text + 'No "exit" seed evaluated.\n'


def orderings(evals) -> list[str]:
    """The paper's claims Belief > Predict, > GRU, > Random, checked cell by cell at 2 standard errors, on
    the three tabletop scenes of localisation and navigation and on the drawer; then the gaps to the
    scripted references that read the truth, on localisation and the drawer (upper references, not claims
    of the paper)."""
    lines = []
    cells = [(task, scene) for task in ("localization", "navigation") for scene in SCENES]
    for task, scene in [*cells, ("drawer", "uncluttered")]:
        where = "drawer" if task == "drawer" else f"{task}, {scene}"
        for other in ("ppo-predict", "ppo-gru", "random-belief"):
            gap = belief_gap(evals, other, task, scene)
            if gap is None:
                continue
            d, se = gap
            verdict = "holds" if d > 2 * se else ("reversed" if d < -2 * se else "not resolved")
            lines.append(
                f"- {where}: PPO-Belief − {AGENT_LABELS[other]} = {d:+.2f} ± {se:.2f}: "
                f"the ordering {verdict} at 2 s.e."
            )
    references = [("localization", s, "knows its position") for s in SCENES]
    for task, scene, knows in [*references, ("drawer", "uncluttered", "knows the displacement")]:
        gap = belief_gap(evals, "scripted", task, scene)
        if gap is not None:
            where = "drawer" if task == "drawer" else f"{task}, {scene}"
            lines.append(
                f"- {where}: PPO-Belief − the scripted reference ({knows}) = {gap[0]:+.2f} ± {gap[1]:.2f}"
            )
    return lines


def belief_gap(evals, other: str, task: str, scene: str = "uncluttered") -> tuple[float, float] | None:
    """PPO-Belief's mean reward minus ``other``'s in one cell, with the standard error of the difference;
    None unless both cells were run with a standard error."""
    b, o = cell(evals, "ppo-belief", task, scene), cell(evals, other, task, scene)
    if b is None or o is None or b[1] is None or o[1] is None:
        return None
    return b[0] - o[0], math.hypot(b[1], o[1])


# ---------------------------------------------------------------------------------------------------
# PPO-Belief's success against the other learned agents', over training seeds


def import_rliable():
    """rliable's ``library`` and ``metrics``, or an error that says how to install it."""
    try:
        from rliable import library as rly
        from rliable import metrics
    except ImportError as err:
        raise RuntimeError('the CIs over seeds need rliable: pip install -e ".[figures]"') from err
    return rly, metrics


@contextlib.contextmanager
def numpy_global_seed(seed: int) -> Iterator[None]:
    """NumPy's global generator seeded with ``seed`` inside the block, and as it was after it."""
    # rliable's bootstraps (1.2.0) draw their resamples with np.random.choice, whatever random_state they
    # are given: without this a CI would change from one process to the next
    state = np.random.get_state()  # noqa: NPY002  (the global generator is the point)
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def interval_estimate(scores, func, reps: int = BOOTSTRAP_REPS) -> tuple[float, float, float]:
    """``(point, lo, hi)`` of ``func`` on ``scores`` (one matrix, or a list of matrices resampled
    independently), with rliable's 95 % stratified-bootstrap CI over runs, the same for every call."""
    rly, _ = import_rliable()
    with warnings.catch_warnings(), numpy_global_seed(0):
        warnings.simplefilter("ignore", FutureWarning)  # arch warns about the RandomState rliable hands it
        point, interval = rly.get_interval_estimates(
            {"x": scores}, func, reps=reps, random_state=np.random.RandomState(0)
        )
    return float(point["x"][0]), float(interval["x"][0, 0]), float(interval["x"][1, 0])


def seed_success(evals, agent: str, task: str, scene: str) -> dict[int, float]:
    """``{seed: success rate}`` of each training seed's noise-free evaluation of ``task`` on ``scene``."""
    return {
        int(e["policy"][1:]): float(e["success_rate"]) for e in evals
        if (e["agent"], e["task"], e["scene"]) == (agent, task, scene) and e["policy"][1:].isdigit()
        and e["transition_noise"] == 0 and e["observation_noise"] == 0
    }  # fmt: skip


def difference_ci(belief: Sequence[float], other: Sequence[float]) -> tuple[float, float, float]:
    """``(mean(belief) - mean(other), lo, hi)`` over the seeds' scores, the 95 % CI from a stratified
    bootstrap that resamples each agent's seeds independently (rliable)."""
    scores = [np.asarray(belief, float)[:, None], np.asarray(other, float)[:, None]]
    return interval_estimate(scores, lambda b, o: np.array([b.mean() - o.mean()]))


def success_differences(evals, tasks=("localization", "navigation")) -> dict:
    """``{(task, scene, other): (k, m, ci)}``: PPO-Belief's ``k`` and ``other``'s ``m`` seeds and
    :func:`difference_ci` of their success, or ``ci`` None unless both have >= 2 seeds."""
    out = {}
    for task in tasks:
        for scene in SCENES:
            belief = seed_success(evals, "ppo-belief", task, scene)
            for other in DIFF_OTHERS:
                theirs = seed_success(evals, other, task, scene)
                ci = None
                if len(belief) >= 2 and len(theirs) >= 2:
                    ci = difference_ci(
                        [belief[s] for s in sorted(belief)], [theirs[s] for s in sorted(theirs)]
                    )
                out[(task, scene, other)] = (len(belief), len(theirs), ci)
    return out


def difference_verdict(lo: float, hi: float) -> str:
    if lo > 0:
        return "Belief ahead"
    if hi < 0:
        return "Belief behind"
    return "tie: the CI includes 0"


def fmt_difference(k: int, m: int, ci: tuple[float, float, float] | None) -> str:
    if ci is None:
        return f"needs >= 2 seeds per agent (have {k} and {m})"
    d, lo, hi = ci
    return f"{d:+.3f} [{lo:+.3f}, {hi:+.3f}] ({k} vs {m} seeds): {difference_verdict(lo, hi)}"


def difference_section(diffs: dict, tasks: Sequence[str]) -> str:
    """The Markdown section of :func:`success_differences`' rows for ``tasks``."""
    header = ["task, scene", *(f"PPO-Belief − {AGENT_LABELS[o]}" for o in DIFF_OTHERS)]
    rows = [[f"{t}, {s}", *(fmt_difference(*diffs[(t, s, o)]) for o in DIFF_OTHERS)]
            for t in tasks for s in SCENES if (t, s, DIFF_OTHERS[0]) in diffs]  # fmt: skip
    return (
        f"## PPO-Belief − {' and − '.join(AGENT_LABELS[o] for o in DIFF_OTHERS)}: success over training "
        "seeds\n\n"
        "The difference of the agents' mean success rates over their training seeds, each seed's rate from "
        "its evaluation on the scene (all at the same evaluation seed); in brackets its 95 % CI from a "
        "stratified bootstrap over seeds that resamples each agent's seeds independently (rliable, "
        f'{BOOTSTRAP_REPS} resamples, fixed seed). "Ahead" or "behind": the CI excludes 0.\n\n'
        + md_table(header, rows)
    )


# ---------------------------------------------------------------------------------------------------
# RESULTS.md: the tables beside the paper's, both start variants, and the findings they support


def load_blind(root: Path) -> dict[tuple[str, int, str], dict]:
    """``{(task, start_margin, scene): best_share etc.}`` of ``analysis.blind_search``'s JSONs in ``root``."""
    out = {}
    for p in sorted(Path(root).glob("*.json")):
        data = sweep.load_json(p)
        if data is not None and "best_share" in data:
            out[(data["task"], int(data.get("start_margin") or 0), data["scene"])] = data
    return out


def pct(share: dict, se: bool = True) -> str:
    return f"{100 * share['mean']:.1f}" + (f" ± {100 * share['se']:.1f}" if se else "")


def starts_label(margin: int) -> str:
    return f"the {WHOLE} (start margin 0)" if margin == 0 else f"start margin {margin}"


def table_blind(blind: dict) -> str:
    keys = sorted({(task, m) for task, m, _ in blind}, key=lambda k: (k[0] != "localization", k[1]))
    rows = []
    for task, m in keys:
        row = [f"{task}, {starts_label(m)}"]
        for s in SCENES:
            d = blind.get((task, m, s))
            row.append(
                "not run" if d is None else f"{pct(d['best_share'])} ({pct(d['random_share'], False)})"
            )
        rows.append(row)
    return (
        "Share (%) of start pixels from which the best blind action sequence (beam search, "
        "`python -m analysis.blind_search`) touches an object before the hand leaves the image (navigation: or "
        "reaches the goal), ± s.e. over scenes; in brackets, random sequences. Until its first touch an agent "
        "gets the same inputs from every start, so this bounds how often any agent touches.\n\n"
        + md_table(["task, starts", *SCENES], rows)
    )


def load_contact(root: Path) -> dict[str, dict]:
    """``{row: evaluation}`` of ``results/contact/<row>-localization-uncluttered.json``."""
    out = {}
    for p in sorted(Path(root).glob("*-localization-uncluttered.json")):
        data = sweep.load_json(p)
        if data is not None and "contact" in data:
            out[p.name.removesuffix("-localization-uncluttered.json")] = data
    return out


def table_contact(contact: dict[str, dict]) -> str:
    rows = []
    for row, e in contact.items():
        c = e["contact"]
        # None where no episode touched (or none stayed untouched)
        touched, untouched = c.get("ends_if_touched") or {}, c.get("ends_if_untouched") or {}
        rows.append([row, f"{e['episodes']:,}", f"{e['success_rate']:.3f}", f"{c['share_touched']:.3f}",
                     *(f"{d[k]:.3f}" if k in d else "—" for d, k in ((touched, "success"),
                       (untouched, "success"), (untouched, "failure")))])  # fmt: skip
    header = ["agent", "episodes", "success", "touched", "success if touched", "success if never touched",
              "left the image if never touched"]  # fmt: skip
    return (
        f"Localisation, uncluttered scenes, the {WHOLE}, the shipped policies (`ppo-belief-exit-s1`: the "
        '"exit" boundary experiment\'s seed 1): whether the hand touched anything (`contact` of '
        "`analysis.evaluate`'s JSON).\n\n" + md_table(header, rows)
    )


def load_filters(root: Path) -> dict[str, dict]:
    """``{scene: analysis.filter_eval JSON}`` of ``root/filters_<scene>.json``."""
    return {s: d for s in SCENES if (d := sweep.load_json(Path(root) / f"filters_{s}.json")) is not None}


def table_filters(filters: dict[str, dict]) -> str:
    names = list(dict.fromkeys(n for d in filters.values() for n in d["filters"]))
    rows = []
    for n in names:
        row = [n]
        for s in filters:
            r = filters[s]["filters"].get(n)
            row.append("—" if r is None else f"{r['success']:.3f} / {r['nll']:.2f}")
        rows.append(row)
    episodes = ", ".join(f"{s} {d['episodes']}" for s, d in filters.items())
    return (
        f"Random walks of 32 actions (160 pixel moves; {episodes} walks): success (MAP within 1 px of the "
        "truth after the last move) / NLL of the true pixel in nats (uniform: 8.32). `learned-factorized` is "
        "the shipped `tabletop` filter.\n\n"
        + md_table(["filter", *(f"{s} success / NLL" for s in filters)], rows)
    )


def demote(text: str, levels: int = 1) -> str:
    """A generated table's Markdown with its headings ``levels`` down, to sit inside RESULTS.md."""
    return "\n".join("#" * levels + ln if ln.startswith("#") else ln for ln in text.splitlines()) + "\n"


def findings(evals, whole_evals, blind, contact) -> list[str]:
    """The few findings that matter, each number read from the data (``evals``: the default's,
    :func:`default_evals`; ``whole_evals``: the whole image's); a finding whose data is missing is left
    out."""
    out = []
    loc = {m: [blind.get(("localization", m, s)) for s in SCENES] for m in (0, MARGIN)}
    if all(loc[0]) and all(loc[MARGIN]):
        out.append(
            "- **The start decides the bound.** The best blind action sequence touches before leaving from "
            + " / ".join(pct(d["best_share"], False) for d in loc[0])
            + " % of start pixels (uncluttered / cluttered / mesh) with starts over the whole image, against "
            + " / ".join(pct(d["best_share"], False) for d in loc[MARGIN])
            + f" % with starts {MARGIN} px inside the image. Episodes that never touch rarely succeed, so on "
            "the whole image no agent can reach the paper's 95 % localisation, whatever its training."
        )
    belief = [cell(evals, "ppo-belief", "localization", s) for s in SCENES]
    if all(belief):
        paper = PAPER_REWARD[("localization", "ppo-belief")]
        text = (
            f"- **Starting on the table, PPO-Belief comes close to the paper.** With start margin {MARGIN}, "
            "PPO-Belief trained there scores "
            + " / ".join(f"{c[0]:.2f}" for c in belief)
            + " (Table I; paper: "
            + " / ".join(f"{paper[s][0]:.2f}" for s in SCENES)
            + ")"
        )
        gru = cell(evals, "ppo-gru", "localization", "uncluttered")
        rnd = cell(evals, "random-belief", "localization", "uncluttered")
        if gru is not None:
            d, se = belief[0][0] - gru[0], math.hypot(belief[0][1], gru[1])
            text += f"; PPO-Belief − PPO-GRU = {d:+.2f} ± {se:.2f} on uncluttered scenes"
        if rnd is not None:
            d, se = belief[0][0] - rnd[0], math.hypot(belief[0][1], rnd[1])
            text += f", PPO-Belief − Random-Belief = {d:+.2f} ± {se:.2f}"
        out.append(text + ".")
    whole = [cell(whole_evals, "ppo-belief", "localization", s) for s in SCENES]
    if all(whole) and "ppo-belief" in contact:
        c = contact["ppo-belief"]["contact"]
        out.append(
            "- **On the whole image our agents stay far below the paper.** PPO-Belief localises in "
            + " / ".join(f"{w[0]:.2f}" for w in whole)
            + f" (Table I, {WHOLE}); its seed 1 (shipped until the default changed) touches anything in "
            f"{100 * c['share_touched']:.1f} % of uncluttered episodes, localises "
            f"{100 * c['ends_if_touched']['success']:.1f} % of those and "
            f"{100 * c['ends_if_untouched']['success']:.1f} % of the others."
        )
    scripted = [cell(whole_evals, "scripted", "localization", s) for s in SCENES]
    if all(scripted):
        out.append(
            "- **The filter is not the limit.** The scripted reference that knows its start and sweeps the "
            "fingertips across the objects gets the filter's argmax within 1 px in "
            + " / ".join(f"{c[0]:.2f}" for c in scripted)
            + f" % of episodes (Table I, {WHOLE})."
        )
    drawer = {a: cell(evals, a, "drawer", key="success_rate") for a in ("ppo-belief", "scripted")}
    if all(drawer.values()):
        out.append(
            f"- **The drawer learns.** PPO-Belief opens {drawer['ppo-belief'][0]:.3f} of drawers after its "
            f"training, against {drawer['scripted'][0]:.3f} for the scripted reference that knows the "
            "displacement."
        )
    return out


DEFAULT_TABLES = ("table1.md", "table2.md", "table3.md", "table_drawer.md")
WHOLE_TABLES = ("table1_whole_image.md", "table2_whole_image.md", "table3_whole_image.md",
                "table_boundary.md")  # fmt: skip


def results_md_text(evals, whole_evals, tables: dict[str, str], root: Path, figures_link: str,
                    trees: tuple[Path, Path] | None = None) -> str:  # fmt: skip
    """RESULTS.md's text, from the same data as ``paper_figures/*.md`` (``evals``, ``whole_evals``: as
    :func:`findings` takes them) and the JSONs under ``root`` (``blind_search/``, ``contact/``,
    ``filters/``); ``trees``: the default's and the whole image's results trees, as the text names them
    (default: ``root/sweep-margin16``, ``root/sweep``)."""
    default_tree, whole_tree = trees or (Path(root) / f"sweep-margin{MARGIN}", Path(root) / "sweep")
    blind = load_blind(Path(root) / "blind_search")
    contact = load_contact(Path(root) / "contact")
    filters = load_filters(Path(root) / "filters")
    link = (figures_link.rstrip("/") + "/") if figures_link not in ("", ".") else ""
    parts = [
        "# Results",
        "",
        f"Generated by `python paper_figures/make_all.py` from the committed JSONs under `{shown_path(root)}/` "
        "(`results/README.md` indexes them); do not edit by hand. Every agent was trained on uncluttered "
        "scenes only, on 2 CPU cores, at the budgets of REPRODUCTION.md. The tabletop tasks start the hand "
        f"uniformly over the pixels at least {MARGIN} px from every image edge by default (`start_margin="
        f"{MARGIN}`): Tables I-III are that default, from `{shown_path(default_tree)}`. `start_margin=0`, the "
        f"{WHOLE}, is the variant where the earlier runs were made: its tables, from "
        f"`{shown_path(whole_tree)}` (with the drawer's, which has no start margin), follow in a section of "
        "their own.",
        "",
        "## Findings",
        "",
        *(findings(evals, whole_evals, blind, contact) or ["No results yet."]),
        "",
    ]
    for name in DEFAULT_TABLES:
        parts += [demote(tables[name]), f"(`{link}{name}`)", ""]
    parts += [
        "## The blind-search bound, both variants",
        "",
        table_blind(blind) if blind else "Not run.\n",
        f"## Where localisation episodes are lost, {WHOLE}",
        "",
        table_contact(contact) if contact else "Not run.\n",
        f"## The {WHOLE} (start margin 0)",
        "",
        f"Tables I-III with the hand starting anywhere on the image, and the belief's boundary rule, from "
        f"`{shown_path(whole_tree)}`.",
        "",
    ]
    for name in WHOLE_TABLES:
        parts += [demote(tables[name], 2), f"(`{link}{name}`)", ""]
    parts += ["## The filters on random walks", "", table_filters(filters) if filters else "Not run.\n"]
    parts += [f"The paper's orderings checked at 2 standard errors, the IQM and the differences over seeds "
              f"and the figures: `{link}SUMMARY.md`.", ""]  # fmt: skip
    return "\n".join(parts)


# ---------------------------------------------------------------------------------------------------
# Fig. 3: training curves


def tree_curves(results: Path, margin: int | None = None) -> list[dict]:
    """The training curves of a tree; with ``margin``, a tabletop curve at another start margin raises
    :class:`MarginMismatch`."""
    curves = []
    for p in sorted(Path(results).glob("train/*/*/s*/curve.json")):
        if c := sweep.load_json(p):
            check_margin(c, p, margin)
            curves.append(c)
    return curves


def load_curves(results: Path, extra_runs=(), margin: int | None = None, whole_image: Path | None = None):
    """Fig. 3's curves: ``results``' (at ``margin``); with ``whole_image``, the drawer's as
    :func:`drawer_rows` picks them; then ``extra_runs``', which replace a tree's run of the same seed."""
    curves = tree_curves(results, margin)
    if whole_image is not None:
        curves = [*tabletop(curves), *drawer_rows(curves, tree_curves(whole_image, 0))]
    for run in extra_runs:  # a training run outside the tree: agent, task and seed from its policy config
        path = Path(run) / "policy" / "config.json"
        config = sweep.load_json(path)
        if config is None:
            raise FileNotFoundError(
                errno.ENOENT, "--extra-runs: no training run's policy config here", str(path)
            )
        seed = config.get("seed", config.get("args", {}).get("seed"))
        curves.append(
            {"agent": config["agent"], "task": config["task"], "seed": seed, **sweep.read_curve(run)}
        )
    unique = {(c["agent"], c["task"], c["seed"]): c for c in curves if c.get("step")}  # extra runs win
    return list(unique.values())


def mean_band(xs, ys, rng, reps: int = 2000):
    """Mean over seeds of curves ``ys[i](xs[i])`` on a common grid, with a 95 % bootstrap band over seeds."""
    hi = min(x[-1] for x in xs)
    grid = np.unique(np.concatenate([np.asarray(x, float) for x in xs]))
    grid = grid[grid <= hi]
    Y = np.stack([np.interp(grid, x, y) for x, y in zip(xs, ys, strict=True)])
    mean = Y.mean(0)
    if len(Y) < 2:
        return grid, mean, None
    idx = rng.integers(0, len(Y), size=(reps, len(Y)))
    boots = Y[idx].mean(1)
    return grid, mean, np.percentile(boots, [2.5, 97.5], axis=0)


def final_success(evals) -> dict:
    """``{agent: {task: {seed: success}}}``: each training seed's success in its evaluation on uncluttered
    scenes without noise (the tables' episodes, at the evaluation seed every seed shares)."""
    final: dict = {}
    for e in evals:
        noise_free = (e["scene"], e["transition_noise"], e["observation_noise"]) == ("uncluttered", 0, 0)
        if e["policy"][1:].isdigit() and noise_free:  # s<seed>: a policy the sweep trained
            seed = int(e["policy"][1:])
            final.setdefault(e["agent"], {}).setdefault(e["task"], {})[seed] = e["success_rate"]
    return final


def iqm_estimates(evals) -> dict:
    """``{(agent, task): (iqm, lo, hi, n_seeds)}`` of :func:`final_success` for >= 2 seeds; the key
    ``(agent, "all")`` aggregates the tasks over the seeds they share (stratified over tasks).

    The evaluations rather than the curves' last points: thousands of episodes per seed at one shared
    evaluation seed, where the curves end on a few hundred at a seed of each run's own, so the spread
    across seeds is the training's and not the last evaluation's sampling noise."""
    _, metrics = import_rliable()
    scores = {}
    for agent, tasks in final_success(evals).items():
        for task, by_seed in tasks.items():
            if len(by_seed) >= 2:
                scores[(agent, task)] = np.array([by_seed[s] for s in sorted(by_seed)], float)[:, None]
        common = set.intersection(*(set(v) for v in tasks.values()))
        if len(tasks) >= 2 and len(common) >= 2:
            scores[(agent, "all")] = np.array([[tasks[t][s] for t in sorted(tasks)] for s in sorted(common)])
    return {key: (*interval_estimate(matrix, lambda x: np.array([metrics.aggregate_iqm(x)])), len(matrix))
            for key, matrix in scores.items()}  # fmt: skip


def fig3(curves, path: Path, iqm: dict, random_success: dict | None = None) -> None:
    """``random_success``: task -> Random-Belief's ``(success, episodes)`` on uncluttered scenes, drawn as a
    dashed line in the curves' panels: the level a policy must beat to have learned anything."""
    import matplotlib.pyplot as plt

    random_success = random_success or {}

    tasks = list(sweep.TASK_IDS)
    fig, axes = plt.subplots(len(tasks), 3, figsize=(13, 3.2 * len(tasks)), squeeze=False)
    rng = np.random.default_rng(0)
    for r, task in enumerate(tasks):
        ax_s, ax_w, ax_f = axes[r]
        ours = [c for c in curves if c["task"] == task]
        if not ours:
            for ax in axes[r]:
                ax.text(0.5, 0.5, f"{task}: not run", ha="center", va="center", transform=ax.transAxes)
                ax.set_xticks([])
                ax.set_yticks([])
            continue
        agents = [a for a in AGENT_LABELS if any(c["agent"] == a for c in ours)]
        for agent in agents:
            runs = [c for c in ours if c["agent"] == agent]
            for ax, xkey in ((ax_s, "step"), (ax_w, "wall_s")):
                scale = 1.0 if xkey == "step" else 1 / 60
                grid, mean, band = mean_band([np.asarray(c[xkey]) * scale for c in runs],
                                             [c["value"] for c in runs], rng)  # fmt: skip
                ax.plot(
                    grid,
                    mean,
                    color=COLORS[agent],
                    label=f"{AGENT_LABELS[agent]} ({plural(len(runs), 'seed')})",
                )
                if band is not None:
                    ax.fill_between(grid, band[0], band[1], color=COLORS[agent], alpha=0.25, lw=0)
        ax_s.set_xlabel("environment steps")
        ax_w.set_xlabel("wall-clock (min)")
        for ax in (ax_s, ax_w):
            if task in random_success:
                rate, n = random_success[task]
                ax.axhline(rate, color=COLORS["random-belief"], ls="--", lw=1,
                           label=f"{AGENT_LABELS['random-belief']} ({n:,} episodes)")  # fmt: skip
            ax.set_ylabel(f"{task}: eval success")
            ax.set_ylim(-0.02, 1.02)
        ax_s.legend(fontsize=7, loc="best")
        rows = [(a, iqm[(a, task)]) for a in agents if (a, task) in iqm]
        if rows:
            for i, (a, (m, lo, hi, _)) in enumerate(rows):
                ax_f.errorbar(m, i, xerr=[[m - lo], [hi - m]], fmt="o", color=COLORS[a], capsize=3)
            ax_f.set_yticks(
                range(len(rows)), [f"{AGENT_LABELS[a]} ({plural(v[3], 'seed')})" for a, v in rows], fontsize=8
            )
            ax_f.set_xlabel("final success: IQM, 95 % stratified-\nbootstrap CI over seeds (rliable)")
            ax_f.set_xlim(-0.02, 1.02)
            ax_f.set_ylim(-0.75, len(rows) - 0.25)
        else:
            ax_f.text(0.5, 0.5, "IQM needs >= 2 seeds", ha="center", va="center", transform=ax_f.transAxes)
            ax_f.set_xticks([])
            ax_f.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------
# Fig. 4: one PPO-Belief episode per task


def record_episode(policy, task: str, seed: int) -> dict:
    import gymnasium as gym

    import envs  # noqa: F401  (registers the environments)

    env = gym.make(sweep.TASK_IDS[task], scene="uncluttered")
    obs, info = env.reset(seed=seed)
    policy.reset(1)
    beliefs, pixels, estimates = [obs["belief"]], [info["pixel"]], [info["estimate"]]
    first, done = True, False
    while not done:
        a = policy.act(obs, episode_start=np.array([first]))  # every agent's act takes it; the GRU needs it
        first = False
        obs, _, term, trunc, info = env.step(int(np.asarray(a).reshape(())))
        done = term or trunc
        beliefs.append(obs["belief"])
        pixels.append(info["pixel"])
        estimates.append(info["estimate"])
    env.close()
    return {
        "depth": obs["depth"],
        "beliefs": np.array(beliefs),
        "pixels": np.array(pixels),
        "estimates": np.array(estimates),
        "goal": info.get("goal"),
        "success": bool(info["is_success"]),
    }


def fig4(episodes: dict, path: Path, max_frames: int = 8) -> None:
    import matplotlib.pyplot as plt

    from tactile_bayes.plotting import plot_belief

    fig, axes = plt.subplots(len(episodes), max_frames, figsize=(2.2 * max_frames, 2.5 * len(episodes)),
                             squeeze=False)  # fmt: skip
    for r, (task, ep) in enumerate(episodes.items()):
        t = len(ep["beliefs"])
        shown = np.unique(np.linspace(0, t - 1, min(t, max_frames)).round().astype(int))
        for ax in axes[r]:
            ax.axis("off")
        for ax, i in zip(axes[r], shown, strict=False):  # fewer frames than axes
            ax.axis("on")
            plot_belief(
                ep["beliefs"][i], ep["depth"], ep["pixels"][i], ep["estimates"][i], ax=ax, title=f"step {i}"
            )
            ax.plot(ep["pixels"][: i + 1, 1], ep["pixels"][: i + 1, 0], "-", color="lime", lw=0.8)
            if ep["goal"] is not None:
                ax.plot(ep["goal"][1], ep["goal"][0], "*", color="yellow", ms=9)
        axes[r][0].set_ylabel(f"{task}\n({'success' if ep['success'] else 'failure'})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


def fig4_policies(results: Path, given: dict) -> dict:
    """The PPO-Belief policy per task: given, else the shipped one, else the sweep's seed 1; else none."""
    from agents import pretrained

    out = {}
    for task in ("localization", "navigation"):
        trained = sweep.train_dir(results, "ppo-belief", task, 1) / "policy"
        if given.get(task):
            out[task] = given[task]
        elif f"ppo-belief-{task}" in pretrained.available():
            out[task] = f"ppo-belief-{task}"
        elif sweep.final_policy_ok(trained):
            out[task] = str(trained)
    return out


# ---------------------------------------------------------------------------------------------------


def write_text_atomic(path: Path, text: str) -> None:
    atomic_write(path, text.encode())


def shown_path(path: Path) -> str:  # relative to the repository, so a fresh clone writes the same text
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def build_tables(evals, whole_evals, experiments: Path, default: Variant, whole: Variant,
                 diffs: dict | None = None) -> dict[str, str]:  # fmt: skip
    """``{file name: text}`` of the tables of ``paper_figures/``: ``evals`` (:func:`default_evals`) make
    the default's and the drawer's, ``whole_evals`` the whole image's; ``diffs``: the default's
    :func:`success_differences` (computed when not given)."""
    diffs = success_differences(evals) if diffs is None else diffs
    return {
        "table1.md": table1(evals, default, diffs),
        "table2.md": table2(evals, default, diffs),
        "table3.md": table3(evals, default),
        "table_drawer.md": table_drawer(evals, (default.tree, whole.tree)),
        "table1_whole_image.md": table1(whole_evals, whole),
        "table2_whole_image.md": table2(whole_evals, whole),
        "table3_whole_image.md": table3(whole_evals, whole),
        "table_boundary.md": table_boundary(whole_evals, load_boundary_evals(experiments), whole),
    }


def make_all(
    results: Path,
    out: Path,
    extra_runs=(),
    fig4_given: dict | None = None,
    experiments: Path | None = None,
    results_md: Path | None = None,
    whole_image_results: Path | None = None,
) -> dict:
    """Write every table, figure and SUMMARY.md into ``out``, and RESULTS.md to ``results_md`` (default
    ``out/RESULTS.md``). ``results`` is the sweep's tree of the tabletop default (start margin 16);
    ``whole_image_results`` (default: ``sweep/`` beside it) the tree of the whole image (start margin 0)
    and the drawer. The parent of ``results`` holds ``experiments/`` (unless given), ``blind_search/``,
    ``contact/`` and ``filters/``."""
    from analysis.evaluate import load_policy

    root = Path(results).parent
    whole_tree = Path(whole_image_results) if whole_image_results is not None else root / "sweep"
    if whole_tree.resolve() == Path(results).resolve():
        raise ValueError(
            f"{results}: one tree for both start variants; the default (start margin {MARGIN}) and the "
            f"{WHOLE} (start margin 0) each need their own (results, whole_image_results)"
        )
    out.mkdir(parents=True, exist_ok=True)
    experiments = experiments if experiments is not None else root / "experiments"
    results_md = Path(results_md) if results_md is not None else out / "RESULTS.md"
    default, whole = Variant(DEFAULT, MARGIN, Path(results)), Variant(WHOLE, 0, whole_tree)
    tree_evals, whole_evals = load_evals(default.tree, MARGIN), load_evals(whole.tree, 0)
    evals = default_evals(tree_evals, whole_evals)
    diffs = success_differences(evals)
    tables = build_tables(evals, whole_evals, experiments, default, whole, diffs)
    for name, text in tables.items():
        write_text_atomic(out / name, text)
    link = Path(os.path.relpath(out.absolute(), results_md.absolute().parent)).as_posix()
    write_text_atomic(results_md, results_md_text(evals, whole_evals, tables, root, link,
                                                  (default.tree, whole.tree)))  # fmt: skip
    curves = load_curves(default.tree, extra_runs, MARGIN, whole.tree)
    iqm = iqm_estimates(evals)
    random_success = {
        task: (c[0], c[2]) for task in sweep.TASK_IDS
        if (c := cell(evals, "random-belief", task, key="success_rate")) is not None
    }  # fmt: skip
    fig3(curves, out / "fig3_training.png", iqm, random_success)
    policies = fig4_policies(default.tree, fig4_given or {})
    notes = []
    if policies:
        eps = {}
        for task, name in policies.items():
            policy = load_policy(name, seed=sweep.EVAL_SEED)
            if (policy.config.get("agent"), policy.config.get("task")) != ("ppo-belief", task):
                raise ValueError(
                    f"Fig. 4, {task}: {name} is a {policy.config.get('agent')} policy for "
                    f"{policy.config.get('task')}; expected a ppo-belief policy for {task}"
                )
            eps[task] = record_episode(policy, task, sweep.EVAL_SEED)
        fig4(eps, out / "fig4_belief_sequence.png")
    for task in ("localization", "navigation"):
        if task in policies:
            p = Path(policies[task])
            notes.append(f"- Fig. 4, {task}: policy `{shown_path(p.absolute()) if p.exists() else p}`.")
        else:
            notes.append(
                f"- Fig. 4, {task}: skipped: no trained PPO-Belief policy (none shipped, given or swept)."
            )
    summary = [
        "# Reproduction summary",
        "",
        f"Generated by `python paper_figures/make_all.py` from `{shown_path(default.tree)}` (the {DEFAULT}; "
        f"{plural(len(tree_evals), 'evaluation file')}) and `{shown_path(whole.tree)}` (the {WHOLE} and "
        f"the drawer; {plural(len(whole_evals), 'evaluation file')}); {plural(len(curves), 'training curve')}.",
        "",
        f"- The {DEFAULT}: [Table I: localisation](table1.md), [Table II: navigation](table2.md), "
        "[Table III: noise](table3.md), [drawer](table_drawer.md)",
        f"- The {WHOLE}: [Table I](table1_whole_image.md), [Table II](table2_whole_image.md), "
        "[Table III](table3_whole_image.md), [the belief's boundary rule](table_boundary.md)",
        "- Fig. 3: `fig3_training.png`" + ("; Fig. 4: `fig4_belief_sequence.png`" if policies else ""),
        "",
        f"## The paper's orderings (PPO-Belief above the others), by 2 standard errors, {DEFAULT}",
        "",
        *(orderings(evals) or ["No cell has both agents evaluated yet."]),
        "",
        f"## Final success across training seeds (IQM, 95 % stratified-bootstrap CI, rliable), {DEFAULT}",
        "",
        "Each seed's success over its evaluation episodes on uncluttered scenes (the tables' evaluations).",
        "",
        *([f"- {AGENT_LABELS[a]}, {t}: {m:.3f} [{lo:.3f}, {hi:.3f}] over {n} seeds"
           for (a, t), (m, lo, hi, n) in sorted(iqm.items())] or ["No agent has >= 2 seeds yet."]),
        "",
        difference_section(diffs, ("localization", "navigation")),
        *notes,
        "",
    ]  # fmt: skip
    write_text_atomic(out / "SUMMARY.md", "\n".join(summary))
    return {"tables": tables, "evals": len(tree_evals) + len(whole_evals), "curves": len(curves), "iqm": iqm,
            "differences": diffs, "fig4": policies}  # fmt: skip


@dataclasses.dataclass
class Args:
    results: Path = ROOT / "results" / f"sweep-margin{MARGIN}"
    """the sweep's results tree of the tabletop default (start margin 16) to read (and, with --run, to
    fill): Tables I-III, Fig. 3 and 4"""
    whole_image_results: Path = ROOT / "results" / "sweep"
    """the sweep's results tree of the whole image (start margin 0) and of the drawer to read (and, with
    --run, to fill)"""
    out: Path = HERE
    """where the tables, figures and SUMMARY.md are written"""
    run: bool = False
    """first run the missing jobs of the plan through the sweep, at both start margins"""
    sweep_args: str = ""
    """extra arguments for every sweep call (budgets, backend), one shell-quoted string"""
    extra_runs: tuple[Path, ...] = ()
    """training run directories to add to Fig. 3"""
    fig4_localization: str | None = None
    """PPO-Belief policy for Fig. 4's localisation episode (name or path); None: shipped or swept"""
    fig4_navigation: str | None = None
    """PPO-Belief policy for Fig. 4's navigation episode (name or path); None: shipped or swept"""
    results_md: Path = ROOT / "RESULTS.md"
    """where RESULTS.md (the tables, both start variants and the findings) is written"""


def make_all_command(a: Args) -> dict:
    """Run the plan's missing jobs (with ``a.run``, :func:`run_plan`), then write every table and figure;
    returns :func:`make_all`'s summary."""
    if a.run:
        for argv in run_plan(a.results, a.whole_image_results, a.sweep_args):
            sweep.main(argv)
    res = make_all(Path(a.results).resolve(), Path(a.out), a.extra_runs,
                   {"localization": a.fig4_localization, "navigation": a.fig4_navigation},
                   results_md=a.results_md, whole_image_results=Path(a.whole_image_results).resolve())  # fmt: skip
    print(f"make_all: {res['evals']} evaluations, {res['curves']} curves -> {a.out}")
    return res


def main(argv: Sequence[str] | None = None) -> dict:
    """The command line (``argv``, default ``sys.argv[1:]``): parse it into :class:`Args` and run it."""
    return cli.run(make_all_command, Args, prog="python paper_figures/make_all.py", argv=argv,
               description=__doc__.split("\n\n")[0])  # fmt: skip


if __name__ == "__main__":
    main()
