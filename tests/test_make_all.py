"""paper_figures/make_all.py: the tables against the JSONs they are built from, Fig. 3's statistics, Fig. 4."""

from __future__ import annotations

import itertools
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


def trees(tmp_path: Path) -> tuple[Path, Path]:
    """The default's and the whole image's trees, side by side as in the repository's results/."""
    return tmp_path / "results" / f"sweep-margin{mk.MARGIN}", tmp_path / "results" / "sweep"


def default_variant(tree: Path) -> mk.Variant:
    return mk.Variant(mk.DEFAULT, mk.MARGIN, tree)


def whole_variant(tree: Path) -> mk.Variant:
    return mk.Variant(mk.WHOLE, 0, tree)


def write_default_eval(results: Path, agent, task, policy, **values) -> dict:
    """An evaluation of the default's tree, at its start margin (the drawer's has none)."""
    margin = {} if task == "drawer" else {"start_margin": mk.MARGIN}
    return write_eval(results, agent, task, policy, **margin, **values)


def fake_policies(tmp_path: Path) -> dict:
    """Real (untrained) PPO-Belief policies, exported as training exports them, per task."""
    from agents import common, ppo_belief

    given = {}
    for task in ("localization", "navigation"):
        args = ppo_belief.Args(task=task)
        channels = ppo_belief.input_channels(task)
        config = common.policy_config(args, 4, channels, "max", "ppo-belief")
        torch.manual_seed(0)
        given[task] = str(common.export_policy(ppo_belief.build_agent(config), config, tmp_path / task))
    return given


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

    text = mk.table1(mk.load_evals(results), whole_variant(results))
    assert text.startswith(f"# Table I: active localisation, whole image (`{results}`)")
    belief = table_row(text, "PPO-Belief")
    se = math.sqrt(a["reward_se"] ** 2 + b["reward_se"] ** 2) / 2
    assert belief[1:3] == ["95.13 ± 0.21", f"{85.0:.2f} ± {se:.2f} (n=2000, 2 seeds)"]
    assert belief[4] == belief[6] == "not run"
    assert table_row(text, "PPO-GRU")[5:] == ["76.20 ± 0.42", "70.25 ± 0.12 (n=100)"]
    random_row = table_row(text, "Random-Belief")
    assert random_row[4] == f"{real['mean_reward']:.2f} ± {real['reward_se']:.2f} (n=6)"
    assert random_row[3] == "— (not tabulated)"
    assert table_row(text, "PPO-Predict")[2] == "not run"

    t3 = mk.table3(mk.load_evals(results), whole_variant(results))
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
    scripted_row = table_row(mk.table1(mk.load_evals(results), whole_variant(results)),
                             mk.LOCALIZATION_LABELS["scripted"])  # fmt: skip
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
    results, whole = trees(tmp_path)
    out = tmp_path / "figs"
    write_default_eval(
        results, "ppo-belief", "navigation", "s1", scene="mesh", mean_length=11.5, length_se=0.25
    )
    # seeds enough that the CIs would move with the resamples of an unseeded generator
    belief, gru = (0.61, 0.74, 0.69, 0.83, 0.52), (0.55, 0.7, 0.41, 0.66)
    for agent, rates in (("ppo-belief", belief), ("ppo-gru", gru)):
        for seed, rate in enumerate(rates, 1):
            write_default_eval(results, agent, "localization", f"s{seed}", success_rate=rate)
    write_eval(whole, "ppo-belief", "localization", "s1", mean_reward=35.25)
    given = fake_policies(tmp_path)
    res = mk.make_all(results, out, fig4_given=given)
    names = [*mk.DEFAULT_TABLES, *mk.WHOLE_TABLES, "SUMMARY.md", "RESULTS.md", "fig3_training.png",
             "fig4_belief_sequence.png"]  # fmt: skip
    assert all((out / n).is_file() for n in names)
    lengths = res["tables"]["table2.md"].split("## Mean episode length")[1]
    assert table_row(lengths, "PPO-Belief")[-2:] == ["10.41", "11.50 ± 0.25 (n=100)"]
    first = {n: (out / n).read_bytes() for n in names}
    with mk.numpy_global_seed(12345):  # another state of NumPy's global generator, which rliable draws from
        mk.make_all(results, out, fig4_given=given)
    assert {n: (out / n).read_bytes() for n in first} == first
    summary = (out / "SUMMARY.md").read_text()
    assert "PPO-Belief, localization: " in summary and "over 5 seeds" in summary
    d = np.mean(belief) - np.mean(gru)
    assert table_row(summary, "localization, uncluttered")[1].startswith(f"{d:+.3f} [")
    assert "Fig. 4, navigation: policy" in summary
    with pytest.raises(ValueError, match="expected a ppo-belief policy for navigation"):
        mk.make_all(results, out, fig4_given={"navigation": given["localization"]})
    assert json.loads(json.dumps(res["fig4"])) == given
    with pytest.raises(ValueError, match="one tree for both start variants"):
        mk.make_all(results, out, whole_image_results=results)


def test_boundary_table_pairs_each_exit_seed_with_the_same_seed_under_stay(tmp_path):
    default, results = trees(tmp_path)  # the boundary experiment was run on the whole image
    experiments = tmp_path / "experiments"
    for seed, stay, ex in ((1, 30.0, 34.5), (2, 40.0, 39.0)):
        write_eval(results, "ppo-belief", "localization", f"s{seed}", mean_reward=stay, reward_se=0.3)
        d = experiments / "belief-boundary-exit" / f"s{seed}"
        d.mkdir(parents=True)
        data = {"agent": "ppo-belief", "task": "localization", "scene": "uncluttered", "episodes": 100,
                "mean_reward": ex, "reward_se": 0.4, "belief_boundary": "exit"}  # fmt: skip
        evaluate.write_json_atomic(d / "eval_uncluttered.json", data)
    # a noisy evaluation of the same seed is not the "stay" cell, nor is the default tree's evaluation
    write_eval(results, "ppo-belief", "localization", "s1", tn=0.05, mean_reward=1.0)
    write_default_eval(default, "ppo-belief", "localization", "s1", mean_reward=90.0)
    text = mk.table_boundary(
        mk.load_evals(results), mk.load_boundary_evals(experiments), whole_variant(results)
    )
    assert text.splitlines()[0].endswith(f"whole image (`{results}`)")
    assert table_row(text, "1")[1:4] == ["30.00 ± 0.30", "34.50 ± 0.40", "+4.50 ± 0.50"]
    assert table_row(text, "2")[1:4] == ["40.00 ± 0.30", "39.00 ± 0.40", "-1.00 ± 0.50"]
    assert table_row(text, "2")[4:6] == ["not run", "not run"]  # no cluttered evaluation of either rule
    assert table_row(text, "mean")[3] == "+1.75 over 2 seeds"
    res = mk.make_all(default, tmp_path / "figs", experiments=experiments)
    assert (tmp_path / "figs" / "table_boundary.md").read_text() == text == res["tables"]["table_boundary.md"]


def write_json(path: Path, data: dict) -> dict:
    path.parent.mkdir(parents=True, exist_ok=True)
    evaluate.write_json_atomic(path, data)
    return data


def test_results_md_leads_with_the_default_and_keeps_the_whole_image(tmp_path):
    root = tmp_path / "results"
    results, whole = trees(tmp_path)
    out = tmp_path / "figs"
    write_eval(whole, "ppo-belief", "localization", "s1", mean_reward=35.25, reward_se=0.5)
    for scene, belief, gru in (("uncluttered", 88.5, 87.0), ("cluttered", 94.0, 93.0), ("mesh", 87.0, 89.0)):
        for agent, reward in (("ppo-belief", belief), ("ppo-gru", gru)):
            write_default_eval(results, agent, "localization", "s1", scene=scene, mean_reward=reward,
                               reward_se=0.25, episodes=1000)  # fmt: skip
    for scene, whole_share, inside in (
        ("uncluttered", 0.634, 0.991),
        ("cluttered", 0.769, 1.0),
        ("mesh", 0.736, 1.0),
    ):
        for m, share, name in ((None, whole_share, scene), (mk.MARGIN, inside, f"{scene}_margin{mk.MARGIN}")):
            data = {"task": "localization", "scene": scene, "best_share": {"mean": share, "se": 0.005},
                    "random_share": {"mean": share / 2, "se": 0.01}}  # fmt: skip
            write_json(root / "blind_search" / f"localization_{name}.json",
                       data if m is None else {**data, "start_margin": m})  # fmt: skip
    res = mk.make_all(results, out, results_md=root.parent / "RESULTS.md")
    text = (root.parent / "RESULTS.md").read_text()
    default_heading = f"## Table I: active localisation, {mk.DEFAULT} (`{results}`)"
    whole_heading = f"### Table I: active localisation, whole image (`{whole}`)"
    assert text.index(default_heading) < text.index("## The blind-search bound") < text.index(whole_heading)
    default_table = text.split(default_heading)[1]
    assert table_row(default_table, "PPO-Belief")[1:3] == ["95.13 ± 0.21", "88.50 ± 0.25 (n=1000)"]
    assert table_row(default_table, "PPO-GRU")[6] == "89.00 ± 0.25 (n=1000)"
    assert table_row(text.split(whole_heading)[1], "PPO-Belief")[2] == "35.25 ± 0.50 (n=100)"
    assert "Start on the table" not in text  # the earlier experiment's table: the default's Table I now
    blind = text.split("## The blind-search bound")[1]
    assert table_row(blind, "localization, the whole image (start margin 0)")[1:] == [
        "63.4 ± 0.5 (31.7)", "76.9 ± 0.5 (38.5)", "73.6 ± 0.5 (36.8)"]  # fmt: skip
    assert table_row(blind, f"localization, start margin {mk.MARGIN}")[1] == "99.1 ± 0.5 (49.5)"
    assert "63.4 / 76.9 / 73.6 % of start pixels" in text and "99.1 / 100.0 / 100.0 % with starts" in text
    assert "PPO-Belief trained there scores 88.50 / 94.00 / 87.00 (Table I;" in text
    assert f"PPO-Belief − PPO-GRU = +1.50 ± {math.hypot(0.25, 0.25):.2f} on uncluttered scenes" in text
    assert res["tables"]["table1.md"] == (out / "table1.md").read_text()
    assert "(`figs/table1.md`)" in text and "(`figs/table1_whole_image.md`)" in text  # relative links


def test_default_and_whole_image_tables_come_from_their_own_trees(tmp_path):
    results, whole = trees(tmp_path)
    write_default_eval(results, "ppo-belief", "localization", "s1", mean_reward=88.0, reward_se=0.5)
    write_eval(whole, "ppo-belief", "localization", "s1", mean_reward=35.0, reward_se=0.5)
    write_default_eval(results, "ppo-belief", "navigation", "s1", tn=0.1, mean_reward=61.0, reward_se=0.5)
    write_eval(whole, "ppo-belief", "navigation", "s1", tn=0.1, mean_reward=11.0, reward_se=0.5)
    # the drawer: an agent's rows from the default tree where it has any, else from the whole-image tree
    write_default_eval(results, "scripted", "drawer", "scripted", success_rate=0.96, episodes=100)
    write_eval(whole, "scripted", "drawer", "scripted", success_rate=0.5, episodes=100)
    write_eval(whole, "ppo-belief", "drawer", "s1", success_rate=0.8, episodes=100)
    res = mk.make_all(results, tmp_path / "figs")
    t = res["tables"]
    assert t["table1.md"].startswith(f"# Table I: active localisation, {mk.DEFAULT} (`{results}`)")
    assert t["table1_whole_image.md"].startswith(f"# Table I: active localisation, whole image (`{whole}`)")
    assert t["table2.md"].startswith(f"# Table II: navigation, {mk.DEFAULT} (`{results}`)")
    assert t["table3_whole_image.md"].startswith(
        f"# Table III: PPO-Belief under noise, whole image (`{whole}`)"
    )
    assert table_row(t["table1.md"], "PPO-Belief")[2] == "88.00 ± 0.50 (n=100)"
    assert table_row(t["table1_whole_image.md"], "PPO-Belief")[2] == "35.00 ± 0.50 (n=100)"
    assert table_row(t["table3.md"], "n_t = 0.1")[4] == "61.00 ± 0.50 (n=100)"
    assert table_row(t["table3_whole_image.md"], "n_t = 0.1")[4] == "11.00 ± 0.50 (n=100)"
    assert f"(`{whole}`; `{results}` for an agent evaluated there)" in t["table_drawer.md"].splitlines()[0]
    assert table_row(t["table_drawer.md"], mk.DRAWER_LABELS["scripted"])[1] == "0.960 ± 0.020 (n=100)"
    assert table_row(t["table_drawer.md"], "PPO-Belief")[1] == "0.800 ± 0.040 (n=100)"
    assert (
        "PPO-Belief − PPO-GRU" in t["table1.md"] and "PPO-Belief − PPO-GRU" not in t["table1_whole_image.md"]
    )
    assert "navigation, uncluttered" in t["table2.md"] and "localization, uncluttered" not in t["table2.md"]


def test_a_tabletop_evaluation_at_another_margin_than_its_trees_is_an_error(tmp_path):
    results, whole = trees(tmp_path)
    write_default_eval(results, "ppo-belief", "drawer", "s1")  # the drawer has no margin: no error
    write_default_eval(whole, "ppo-belief", "localization", "s1")
    stray = write_eval(results, "ppo-gru", "localization", "s2", scene="mesh")  # no start_margin: 0
    path = sweep.eval_path(results, sweep.Job("eval", "ppo-gru", "localization", 2, "mesh"))
    assert "start_margin" not in stray and path.is_file()
    with pytest.raises(mk.MarginMismatch, match=rf"{path}: made at start margin 0, .* \(expected 16\)"):
        mk.make_all(results, tmp_path / "figs", whole_image_results=tmp_path / "nowhere")
    assert len(mk.load_evals(results)) == 2  # without a margin, nothing is checked
    path.unlink()
    whole_path = sweep.eval_path(whole, sweep.Job("eval", "ppo-belief", "localization", 1))
    with pytest.raises(mk.MarginMismatch, match=rf"{whole_path}: made at start margin 16, .* \(expected 0\)"):
        mk.make_all(results, tmp_path / "figs")
    write_json(
        results / "train" / "ppo-gru" / "localization" / "s1" / "curve.json",
        {"agent": "ppo-gru", "task": "localization", "seed": 1, "step": [1], "wall_s": [1], "value": [0]},
    )
    with pytest.raises(mk.MarginMismatch, match="curve.json: made at start margin 0"):
        mk.load_curves(results, margin=mk.MARGIN)


def seed_evals(agent: str, rates, task="localization", scene="uncluttered") -> list[dict]:
    """Evaluations of training seeds 1, 2, ... of one cell, as :func:`mk.load_evals` returns them."""
    return [{"agent": agent, "task": task, "scene": scene, "transition_noise": 0.0, "observation_noise": 0.0,
             "policy": f"s{s}", "success_rate": r} for s, r in enumerate(rates, 1)]  # fmt: skip


def exact_quantiles(belief, other, q=(0.025, 0.975)) -> list[float]:
    """Quantiles of the difference of means over every resample of each agent's seeds (all equally
    likely): the distribution the bootstrap draws from, enumerated."""
    diffs = sorted(np.mean(b) - np.mean(o) for b in itertools.product(belief, repeat=len(belief))
                   for o in itertools.product(other, repeat=len(other)))  # fmt: skip
    return [diffs[math.ceil(p * len(diffs)) - 1] for p in q]  # the smallest value whose CDF reaches p


def test_the_difference_ci_is_the_bootstrap_over_each_agents_seeds():
    pytest.importorskip("rliable", reason='rliable is not installed (pip install -e ".[figures]")')
    belief, other = [0.62, 0.8], [0.5, 0.71]
    d, lo, hi = mk.difference_ci(belief, other)
    assert d == np.mean(belief) - np.mean(other)
    # 2 seeds each: the extreme resamples each have probability 1/16 > 2.5 %, so the CI's ends are the
    # smallest and the largest difference; resampling the pairs of seeds together would give narrower ends
    assert exact_quantiles(belief, other) == [min(belief) - max(other), max(belief) - min(other)]
    assert (lo, hi) == pytest.approx(exact_quantiles(belief, other), abs=1e-12)
    # 3 against 2: an extreme has probability 1/108, so the ends lie inside the extremes, near the exact
    # quantiles (one atom of the distribution either side, for 2000 resamples)
    belief = [0.62, 0.8, 0.7]
    d, lo, hi = mk.difference_ci(belief, other)
    assert d == pytest.approx(np.mean(belief) - np.mean(other), abs=1e-15)
    assert min(belief) - max(other) < lo <= d <= hi < max(belief) - min(other)
    q_lo, q_hi = exact_quantiles(belief, other)
    assert abs(lo - q_lo) <= 0.05 and abs(hi - q_hi) <= 0.05


@pytest.mark.parametrize(
    ("belief", "other", "verdict"),
    [
        ([0.8, 0.9], [0.3, 0.4], "Belief ahead"),
        ([0.3, 0.4], [0.8, 0.9], "Belief behind"),
        ([0.5, 0.9], [0.6, 0.7], "tie: the CI includes 0"),
    ],
)
def test_the_difference_says_whether_its_ci_excludes_zero(belief, other, verdict):
    pytest.importorskip("rliable", reason='rliable is not installed (pip install -e ".[figures]")')
    evals = seed_evals("ppo-belief", belief) + seed_evals("ppo-gru", other) + seed_evals("ppo-predict", [0.1])
    # neither a shipped policy nor a noisy evaluation is a seed
    evals += [{**seed_evals("ppo-gru", [1.0])[0], "policy": "shipped"},
              {**seed_evals("ppo-belief", [0.0])[0], "transition_noise": 0.1}]  # fmt: skip
    diffs = mk.success_differences(evals)
    k, m, (d, lo, hi) = diffs[("localization", "uncluttered", "ppo-gru")]
    assert (k, m) == (2, 2) and (lo, hi) == pytest.approx(exact_quantiles(belief, other), abs=1e-12)
    row = table_row(mk.difference_section(diffs, ("localization",)), "localization, uncluttered")
    assert row[1] == f"{d:+.3f} [{lo:+.3f}, {hi:+.3f}] (2 vs 2 seeds): {verdict}"
    assert row[2] == "needs >= 2 seeds per agent (have 2 and 1)"
    assert table_row(mk.difference_section(diffs, ("navigation",)), "navigation, mesh")[1] == (
        "needs >= 2 seeds per agent (have 0 and 0)"
    )


def test_run_plans_the_tabletop_default_and_the_whole_image_into_their_own_trees(tmp_path, capsys):
    results, whole = trees(tmp_path)
    calls = mk.run_plan(results, whole, "--episodes 7 --dry-run")
    tasks = {t for argv in calls for t in argv[argv.index("--tasks") + 1 :] if t in sweep.TASK_IDS}
    default = [c for c in calls if str(results) in c]
    assert tasks == set(sweep.TASK_IDS) and len(default) + len(mk.PLAN) == len(calls)
    for argv in default:
        i = argv.index("--start-margin")
        assert argv[i : i + 4] == ["--start-margin", str(mk.MARGIN), "--results", str(results)]
        assert "drawer" not in argv and argv[-3:] == ["--episodes", "7", "--dry-run"]  # the override last
    for plan, argv in zip(mk.PLAN, calls[len(default) :], strict=True):
        assert argv == [*plan, "--start-margin", "0", "--bootstrap-truncation", "--results", str(whole),
                        "--episodes", "7", "--dry-run"]  # fmt: skip
    lines = []
    for argv in calls:  # the sweep lists each call's jobs, runs none
        sweep.main(argv)
        lines.append(capsys.readouterr().out.splitlines())
    assert all(ln.startswith("todo  ") for call in lines for ln in call) and all(lines)
    assert not any("-drawer-" in ln for call in lines[: len(default)] for ln in call)
    assert any("train-ppo-belief-drawer-s3" in ln for call in lines[len(default) :] for ln in call)
    assert any("train-ppo-gru-navigation-s2" in ln for ln in lines[0])
    assert not results.exists() and not whole.exists()  # a dry run writes nothing


def test_committed_results_md_is_up_to_date():
    root = mk.ROOT / "results"
    default = default_variant(root / f"sweep-margin{mk.MARGIN}")
    whole = whole_variant(root / "sweep")
    whole_evals = mk.load_evals(whole.tree, 0)
    evals = mk.default_evals(mk.load_evals(default.tree, mk.MARGIN), whole_evals)
    tables = mk.build_tables(evals, whole_evals, root / "experiments", default, whole)
    expected = mk.results_md_text(
        evals, whole_evals, tables, root, "paper_figures", (default.tree, whole.tree)
    )
    assert (mk.ROOT / "RESULTS.md").read_text() == expected, "run `python paper_figures/make_all.py`"
