"""paper_figures/make_all.py: the tables against the JSONs they are built from, Fig. 3's statistics, Fig. 4."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from analysis import evaluate, sweep
from paper_figures import make_all as mk


def write_eval(results: Path, agent, task, policy, scene="uncluttered", tn=0.0, on=0.0, **values) -> dict:
    data = {"agent": agent, "task": task, "scene": scene, "episodes": 100, "seed": sweep.EVAL_SEED,
            "transition_noise": tn, "observation_noise": on, "success_rate": 0.5, "mean_reward": 50.0,
            "reward_se": 5.0, "mean_length": 10.0, "length_se": 1.0, "steps_per_s": 1.0, **values}  # fmt: skip
    seed = int(policy[1:]) if policy[1:].isdigit() else None
    job = sweep.Job("eval", agent, task, seed, scene, tn, on)
    evaluate.write_json_atomic(sweep.eval_path(results, job), data)
    return data


def table_row(text: str, label: str) -> list[str]:
    line = next(ln for ln in text.splitlines() if ln.startswith(f"| {label} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_table1_cells_are_the_evaluation_jsons(tmp_path):
    results = tmp_path / "sweep"
    # a real evaluation, written by analysis.evaluate's command line into the tree's layout
    rnd = sweep.eval_path(results, sweep.Job("eval", "random-belief", "localization", None, "cluttered"))
    real = evaluate.main(["--agent", "random-belief", "--task", "localization", "--scene", "cluttered",
                          "--episodes", "6", "--seed", "5", "--num-envs", "2", "--no-progress",
                          "--json", str(rnd)])  # fmt: skip
    # two training seeds of one cell, and a shipped policy that the trained seeds take precedence over
    a = write_eval(
        results, "ppo-belief", "localization", "s1", mean_reward=90.0, reward_se=0.3, episodes=1000
    )
    b = write_eval(
        results, "ppo-belief", "localization", "s2", mean_reward=80.0, reward_se=0.4, episodes=1000
    )
    write_eval(results, "ppo-belief", "localization", "shipped", mean_reward=10.0)
    write_eval(
        results, "ppo-gru", "localization", "shipped", scene="mesh", mean_reward=70.25, reward_se=0.125
    )

    text = mk.table1(mk.load_evals(results))
    belief = table_row(text, "PPO-Belief")
    se = math.sqrt(a["reward_se"] ** 2 + b["reward_se"] ** 2) / 2
    assert belief[1:3] == ["95.13 ± 0.21", f"{85.0:.2f} ± {se:.2f} (n=2000, 2 seeds)"]
    assert belief[4] == belief[6] == "not run"
    assert table_row(text, "PPO-GRU")[5:] == ["76.20 ± 0.42", "70.25 ± 0.12 (n=100)"]
    random_row = table_row(text, "Random-Belief")
    assert random_row[4] == f"{real['mean_reward']:.2f} ± {real['reward_se']:.2f} (n=6)"
    assert random_row[3] == "— (not tabulated)"
    assert table_row(text, "PPO-Predict")[2] == "not run"

    t3 = mk.table3(mk.load_evals(results))
    assert table_row(t3, "n_t = 0.2")[1:] == ["60.72 ± 0.48", "not run", "43.49 ± 0.49", "not run"]
    assert table_row(t3, "sigma = 0.5")[1] == mk.NOT_LEGIBLE
    drawer = mk.table_drawer(mk.load_evals(results))
    assert "Per handle type: not available" in drawer


def test_orderings_are_checked_at_two_standard_errors_on_every_task(tmp_path):
    results = tmp_path / "sweep"
    write_eval(results, "ppo-belief", "localization", "s1", mean_reward=40.0, reward_se=0.5)
    write_eval(results, "ppo-gru", "localization", "s1", mean_reward=42.0, reward_se=0.5)
    write_eval(results, "ppo-belief", "drawer", "s1", mean_reward=80.0, reward_se=1.0)
    write_eval(results, "random-belief", "drawer", "random", mean_reward=6.0, reward_se=0.5)
    write_eval(results, "scripted", "drawer", "scripted", mean_reward=96.0, reward_se=0.4)
    write_eval(results, "scripted", "localization", "scripted", mean_reward=99.0, reward_se=0.25)
    lines = mk.orderings(mk.load_evals(results))
    se = math.hypot(0.5, 0.5)
    assert lines[0] == (
        f"- localization, uncluttered: PPO-Belief − PPO-GRU = -2.00 ± {se:.2f}: the ordering reversed at 2 s.e."
    )
    assert lines[1].startswith("- drawer: PPO-Belief − Random-Belief = +74.00") and "holds" in lines[1]
    loc_se, gap_se = math.hypot(0.5, 0.25), math.hypot(1.0, 0.4)
    assert lines[2] == (
        f"- localization, uncluttered: PPO-Belief − the scripted reference (knows its position) = "
        f"-59.00 ± {loc_se:.2f}"
    )
    assert (
        lines[3]
        == f"- drawer: PPO-Belief − the scripted reference (knows the displacement) = -16.00 ± {gap_se:.2f}"
    )
    assert len(lines) == 4  # no cell without both agents
    scripted_row = table_row(mk.table1(mk.load_evals(results)), mk.LOCALIZATION_LABELS["scripted"])
    assert scripted_row[1:3] == ["— (not tabulated)", "99.00 ± 0.25 (n=100)"]


def test_iqm_is_rliables_interquartile_mean_of_each_seeds_evaluation():
    pytest.importorskip("rliable", reason='rliable is not installed (pip install -e ".[figures]")')
    finals = [0.2, 0.9, 0.5, 0.6]
    curves = [{"agent": "ppo-belief", "task": "localization", "seed": s, "step": [10, 20], "wall_s": [1, 2],
               "value": [0.0, v]} for s, v in enumerate(finals)]  # fmt: skip
    base = {"agent": "ppo-belief", "task": "localization", "scene": "uncluttered", "transition_noise": 0.0,
            "observation_noise": 0.0}  # fmt: skip
    evals = [{**base, "policy": f"s{s}", "success_rate": v} for s, v in enumerate(finals)]
    # neither another scene, a noisy evaluation nor the shipped policy is a seed's final success
    evals += [{**base, "policy": "s0", "scene": "mesh", "success_rate": 1.0},
              {**base, "policy": "s1", "transition_noise": 0.1, "success_rate": 1.0},
              {**base, "policy": "shipped", "success_rate": 1.0}]  # fmt: skip
    assert mk.final_success(evals) == {"ppo-belief": {"localization": dict(enumerate(finals))}}
    m, lo, hi, n = mk.iqm_estimates(evals)[("ppo-belief", "localization")]
    assert n == 4 and m == pytest.approx(np.mean(sorted(finals)[1:3]))  # 4 runs: the middle two
    assert min(finals) <= lo <= m <= hi <= max(finals)
    grid, mean, band = mk.mean_band([np.array(c["step"]) for c in curves], [c["value"] for c in curves],
                                    np.random.default_rng(0))  # fmt: skip
    assert grid.tolist() == [10, 20] and mean[-1] == pytest.approx(np.mean(finals))
    assert band[0, -1] <= mean[-1] <= band[1, -1]


def test_make_all_writes_every_output_deterministically(tmp_path):
    from agents import common, ppo_belief

    results, out = tmp_path / "sweep", tmp_path / "figs"
    write_eval(results, "ppo-belief", "navigation", "s1", scene="mesh", mean_length=11.5, length_se=0.25)
    given = {}
    # real (untrained) PPO-Belief policies, exported as training exports them
    for task in ("localization", "navigation"):
        args = ppo_belief.Args(task=task)
        channels = ppo_belief.input_channels(task)
        config = common.policy_config(args, 4, channels, "max", "ppo-belief")
        torch.manual_seed(0)
        given[task] = str(common.export_policy(ppo_belief.build_agent(config), config, tmp_path / task))
    res = mk.make_all(results, out, fig4_given=given)
    names = ["table1.md", "table2.md", "table3.md", "table_drawer.md", "SUMMARY.md", "RESULTS.md",
             "fig3_training.png", "fig4_belief_sequence.png"]  # fmt: skip
    assert all((out / n).is_file() for n in names)
    lengths = res["tables"]["table2.md"].split("## Mean episode length")[1]
    assert table_row(lengths, "PPO-Belief")[-2:] == ["10.41", "11.50 ± 0.25 (n=100)"]
    first = {n: (out / n).read_text() for n in names if n.endswith(".md")}
    mk.make_all(results, out, fig4_given=given)
    assert {n: (out / n).read_text() for n in first} == first
    summary = (out / "SUMMARY.md").read_text()
    assert "No agent has >= 2 seeds yet." in summary and "Fig. 4, navigation: policy" in summary
    with pytest.raises(ValueError, match="expected a ppo-belief policy for navigation"):
        mk.make_all(results, out, fig4_given={"navigation": given["localization"]})
    assert json.loads(json.dumps(res["fig4"])) == given


def test_boundary_table_pairs_each_exit_seed_with_the_same_seed_under_stay(tmp_path):
    results, experiments = tmp_path / "sweep", tmp_path / "experiments"
    for seed, stay, ex in ((1, 30.0, 34.5), (2, 40.0, 39.0)):
        write_eval(results, "ppo-belief", "localization", f"s{seed}", mean_reward=stay, reward_se=0.3)
        d = experiments / "belief-boundary-exit" / f"s{seed}"
        d.mkdir(parents=True)
        data = {"agent": "ppo-belief", "task": "localization", "scene": "uncluttered", "episodes": 100,
                "mean_reward": ex, "reward_se": 0.4, "belief_boundary": "exit"}  # fmt: skip
        evaluate.write_json_atomic(d / "eval_uncluttered.json", data)
    # a noisy evaluation of the same seed is not the "stay" cell
    write_eval(results, "ppo-belief", "localization", "s1", tn=0.05, mean_reward=1.0)
    text = mk.table_boundary(mk.load_evals(results), mk.load_boundary_evals(experiments))
    assert table_row(text, "1")[1:4] == ["30.00 ± 0.30", "34.50 ± 0.40", "+4.50 ± 0.50"]
    assert table_row(text, "2")[1:4] == ["40.00 ± 0.30", "39.00 ± 0.40", "-1.00 ± 0.50"]
    assert table_row(text, "2")[4:6] == ["not run", "not run"]  # no cluttered evaluation of either rule
    assert table_row(text, "mean")[3] == "+1.75 over 2 seeds"
    res = mk.make_all(results, tmp_path / "figs", experiments=experiments)
    assert (tmp_path / "figs" / "table_boundary.md").read_text() == text == res["tables"]["table_boundary.md"]


def write_json(path: Path, data: dict) -> dict:
    path.parent.mkdir(parents=True, exist_ok=True)
    evaluate.write_json_atomic(path, data)
    return data


def test_results_md_holds_both_start_variants_from_their_jsons(tmp_path):
    root = tmp_path / "results"
    results, experiments, out = root / "sweep", root / "experiments", tmp_path / "figs"
    write_eval(results, "ppo-belief", "localization", "s1", mean_reward=35.25, reward_se=0.5)
    margin = experiments / f"start-margin-{mk.MARGIN}"
    ev = {"task": "localization", "episodes": 1000, "reward_se": 0.25, "start_margin": mk.MARGIN}
    for scene, belief, gru in (("uncluttered", 88.5, 87.0), ("cluttered", 94.0, 93.0), ("mesh", 87.0, 89.0)):
        write_json(margin / "ppo-belief" / "s1" / f"eval_{scene}.json",
                   {**ev, "agent": "ppo-belief", "scene": scene, "mean_reward": belief})  # fmt: skip
        write_json(margin / "ppo-gru" / "s1" / f"eval_{scene}.json",
                   {**ev, "agent": "ppo-gru", "scene": scene, "mean_reward": gru})  # fmt: skip
    write_json(margin / "baselines" / "shipped-ppo-belief-localization-uncluttered.json",
               {**ev, "agent": "ppo-belief", "scene": "uncluttered", "mean_reward": 60.0})  # fmt: skip
    for scene, whole, inside in (
        ("uncluttered", 0.634, 0.991),
        ("cluttered", 0.769, 1.0),
        ("mesh", 0.736, 1.0),
    ):
        for m, share, name in ((None, whole, scene), (mk.MARGIN, inside, f"{scene}_margin{mk.MARGIN}")):
            data = {"task": "localization", "scene": scene, "best_share": {"mean": share, "se": 0.005},
                    "random_share": {"mean": share / 2, "se": 0.01}}  # fmt: skip
            write_json(root / "blind_search" / f"localization_{name}.json",
                       data if m is None else {**data, "start_margin": m})  # fmt: skip
    res = mk.make_all(results, out, results_md=root.parent / "RESULTS.md")
    text = (root.parent / "RESULTS.md").read_text()
    margin_table = text.split(f"## Start on the table: localisation with start margin {mk.MARGIN}")[1]
    assert table_row(margin_table, mk.MARGIN_LABELS["ppo-belief"])[1:3] == [
        "95.13 ± 0.21",
        "88.50 ± 0.25 (n=1000)",
    ]
    assert table_row(margin_table, mk.MARGIN_LABELS["ppo-gru"])[6] == "89.00 ± 0.25 (n=1000)"
    assert table_row(margin_table, mk.MARGIN_LABELS["shipped-ppo-belief"])[1:4] == [
        "—",
        "60.00 ± 0.25 (n=1000)",
        "—",
    ]
    assert table_row(margin_table, mk.MARGIN_LABELS["random-belief"])[2] == "not run"
    blind = text.split("## The blind-search bound")[1]
    assert table_row(blind, "localization, the whole image (start margin 0)")[1:] == [
        "63.4 ± 0.5 (31.7)", "76.9 ± 0.5 (38.5)", "73.6 ± 0.5 (36.8)"]  # fmt: skip
    assert table_row(blind, f"localization, start margin {mk.MARGIN}")[1] == "99.1 ± 0.5 (49.5)"
    assert "63.4 / 76.9 / 73.6 % of start pixels" in text and "99.1 / 100.0 / 100.0 % with starts" in text
    assert f"PPO-Belief − PPO-GRU = +1.50 ± {math.hypot(0.25, 0.25):.2f} on uncluttered scenes" in text
    assert "35.25 ± 0.50 (n=100)" in text  # Table I, whole image, inside RESULTS.md
    assert (
        "## Table I: active localisation, whole image" in text
        and res["tables"]["table1.md"] in (out / "table1.md").read_text()
    )
    assert "(`figs/table1.md`)" in text  # links relative to RESULTS.md


def test_committed_results_md_is_up_to_date():
    root = mk.ROOT / "results"
    evals = mk.load_evals(root / "sweep")
    tables = mk.build_tables(evals, root / "experiments")
    expected = mk.results_md_text(evals, tables, root, root / "experiments", "paper_figures")
    assert (mk.ROOT / "RESULTS.md").read_text() == expected, "run `python paper_figures/make_all.py`"
