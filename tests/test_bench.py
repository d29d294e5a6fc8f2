"""``python -m analysis.bench`` runs end to end and writes the keys the issue and BENCHMARKS.md rely on.

Timings are never asserted (the machine is shared); only that every figure is there and is a positive
finite number, and that the Markdown tables render from the JSON alone.
"""

from __future__ import annotations

import json
import math

import pytest

from analysis import bench, bench_report

KEYS = (
    "physics_agent_steps_per_s",
    "single_env_steps_per_s",
    "vec_env_noop_steps_per_s",
    "vec_env_steps_per_s",
    "filter_step_ms",
    "filter_floor_ms",
    "likelihood_maps_per_s",
    "particle_vs_filterpy_speedup",
)


def _positive(x) -> bool:
    return isinstance(x, float | int) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    argv = ["--quick", "--no-training", "--presets", "uncluttered", "--seconds", "0.02", "--repeats", "1"]
    assert bench.main([*argv, "--json", str(out / "b.json"), "--markdown", str(out / "B.md")]) == 0
    return json.loads((out / "b.json").read_text()), (out / "B.md").read_text(), out


def test_json_has_every_key_with_positive_figures(report):
    r, _, _ = report
    for key in KEYS:
        assert key in r, key
    for key in (
        "physics_agent_steps_per_s",
        "single_env_steps_per_s",
        "vec_env_noop_steps_per_s",
        "vec_env_steps_per_s",
    ):
        assert set(r[key]) == {"uncluttered"} and _positive(r[key]["uncluttered"]), key
    assert set(r["filter_step_ms"]) == set(r["filter_floor_ms"]) == {"1", "8"}
    assert all(_positive(v) for v in (*r["filter_step_ms"].values(), *r["filter_floor_ms"].values()))
    assert "factorized" in r["likelihood_maps_per_s"] and all(
        _positive(v) for v in r["likelihood_maps_per_s"].values()
    )
    assert _positive(r["particle_vs_filterpy_speedup"])
    # B = 8 at the benchmark's 1,000 particles and at one particle per cell of the 64 x 64 map, and B = 64,
    # timed in the same run
    rows = r["particle"]["rows"]
    assert [(row["filters"], row["particles"]) for row in rows] == [(8, 1000), (8, 4096), (64, 1000)]
    for row in rows:
        assert all(_positive(row[k]) for k in ("particle_update_ms", "filterpy_loop_ms", "speedup"))
        assert row["fraction_resampled"] == 1.0  # both sides resample every filter at every update
    by_n = r["particle"]["by_particles"]  # the B = 8 rows in the layout of earlier runs
    assert set(by_n) == {"1000", "4096"} and by_n["4096"]["speedup"] == rows[1]["speedup"]
    assert r["particle_vs_filterpy_speedup"] == by_n["1000"]["speedup"] == rows[0]["speedup"]
    assert r["machine"]["cpus"] >= 1 and r["machine"]["torch_threads"] >= 1
    assert r["command"].startswith("python -m analysis.bench --quick")


def test_breakdown_accounts_for_the_shipped_filter_and_bounds_the_ratio(report):
    r, md, _ = report
    b = r["shipped_breakdown"]["uncluttered"]
    assert all(
        _positive(b[k]) for k in ("noop_step_ms", "vector_step_ms", "encode_ms_per_step", "moves_ms_per_step")
    )
    # every restarted episode's image is encoded once (next-step autoreset: the last step's ends wait)
    assert 0 < b["images_encoded_per_step"] <= b["episodes_per_step"] + bench.NUM_ENVS
    assert b["encode_ms_per_step"] + b["moves_ms_per_step"] < b["vector_step_ms"]
    ceiling = r["ratios"]["vec_filter_over_noop_ceiling"]["uncluttered"]
    floor5 = 5 * r["filter_floor_ms"]["8"]
    noop_ms = b["noop_step_ms"]
    assert ceiling == pytest.approx(noop_ms / (noop_ms + b["encode_ms_per_step"] + floor5))
    assert 0 < ceiling < 1
    assert "Where the shipped filter's time goes" in md and f"| {ceiling:.2f} |" in md


def test_markdown_renders_from_the_json_with_the_command(report):
    r, md, out = report
    assert md.count("python -m analysis.bench --quick") >= 4  # beside every table
    assert f"{r['vec_env_steps_per_s']['uncluttered']:,.0f}" in md
    for row in r["particle"]["rows"]:
        b, n = row["filters"], row["particles"]
        assert f"| {b} | {n:,} | {row['particle_update_ms']:.3f} | {row['filterpy_loop_ms']:.3f} |" in md
    again = out / "again.md"
    assert bench.main(["--render", str(out / "b.json"), "--markdown", str(again)]) == 0
    assert again.read_text().split("\n")[3:] == md.split("\n")[3:]
    # a before/after table of ratios from an earlier run's JSON (here the same run: every ratio repeats)
    both = out / "both.md"
    argv = ["--render", str(out / "b.json"), "--baseline", str(out / "b.json"), "--markdown", str(both)]
    assert bench.main(argv) == 0
    text = both.read_text()
    assert "## Before and after the speed work" in text
    b8 = f"{r['ratios']['filter_step_over_floor']['8']:.2f}"
    assert f"| filter step / fused floor, B = 8 | {b8} | {b8} |" in text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--presets", "kitchen"], "--presets: unknown ['kitchen']"),
        (["--repeats", "0"], "--repeats: expected an integer >= 1, got 0"),
        (["--seconds", "nan"], "--seconds: expected a positive number, got nan"),
        (["--render", "results/bench/bench.json"], "--render needs --markdown"),
        (["--particle-only", "--markdown", "B.md"], "--particle-only writes only --json"),
        (["--particle-only", "--sb3"], "--particle-only measures nothing else"),
    ],
)
def test_bad_arguments_exit_with_a_message(capsys, argv, message):
    with pytest.raises(SystemExit) as err:
        bench.main(argv)
    assert err.value.code == 2
    assert f"python -m analysis.bench: error: {message}" in capsys.readouterr().err


def test_particle_only_measures_the_particle_section(tmp_path, capsys):
    path = tmp_path / "p.json"
    argv = ["--particle-only", "--quick", "--seconds", "0.02", "--repeats", "1", "--json", str(path)]
    assert bench.main(argv) == 0
    r = json.loads(path.read_text())
    assert "physics_agent_steps_per_s" not in r and r["settings"]["particle_only"]
    assert [(row["filters"], row["particles"]) for row in r["particle"]["rows"]] == list(bench.PARTICLE_CASES)
    assert r["particle_vs_filterpy_speedup"] == r["particle"]["rows"][0]["speedup"] > 0
    assert r["command"].startswith("python -m analysis.bench --particle-only")
    assert "B= 64 N= 1000: ParticleFilter" in capsys.readouterr().out


def test_markdown_renders_a_particle_section_of_an_earlier_layout():
    old = {
        "filters": 8,
        "by_particles": {
            "1000": {
                "particle_update_ms": 1.056,
                "filterpy_loop_ms": 3.896,
                "speedup": 3.69,
                "fraction_resampled": 1.0,
            }
        },
    }
    lines = bench_report.particle_markdown(old, "python -m analysis.bench")
    assert "| 8 | 1,000 | 1.056 | 3.896 | 3.7x | 1.00 |" in lines


def test_unreadable_json_is_a_user_error(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    for argv, message in (
        (["--render", str(bad), "--markdown", str(tmp_path / "B.md")], "--render: cannot read"),
        (["--render", str(tmp_path / "missing.json"), "--markdown", str(tmp_path / "B.md")], "missing.json"),
    ):
        with pytest.raises(SystemExit) as err:
            bench.main(argv)
        assert err.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "B.md").exists()


def test_training_speed_keys_are_the_runs_own_figures(report):
    r, md, _ = report
    assert r["physics_limit_steps_per_s"] == r["physics_agent_steps_per_s"]["uncluttered"]
    assert r["shipped_over_noop"] == r["ratios"]["vec_filter_over_noop"]
    assert r["noop_over_limit"] == r["ratios"]["vec_noop_over_physics"]
    # --no-training: measured nothing of PPO, and says so rather than inventing a figure
    assert "ppo_training" not in r
    assert all(r[k] is None for k in ("ppo_steps_per_s", "sb3_steps_per_s", "ppo_vs_sb3", "ppo_over_limit"))
    assert "## Training speed against its targets" in md and "not measured" in md


def test_headline_divides_the_training_figures_from_one_section():
    r = {
        "physics_agent_steps_per_s": {"uncluttered": 2000.0, "mesh": 900.0},
        "ratios": {"vec_filter_over_noop": {"uncluttered": 0.5}, "vec_noop_over_physics": {"uncluttered": 0.6}},
        "ppo_training": {"ppo_belief_sps": 500.0, "sb3_ppo_sps": 400.0,
                         "one_shard": {"ppo_belief_sps": 420.0, "ppo_vs_sb3_speedup": 1.05}},
    }  # fmt: skip
    h = bench.headline(r)
    assert h["ppo_vs_sb3"] == 1.25 and h["ppo_over_limit"] == 0.25 and h["physics_limit_steps_per_s"] == 2000.0
    assert h["ppo_one_shard_vs_sb3"] == 1.05 and h["shipped_over_noop"] == {"uncluttered": 0.5}
    skipped = bench.headline({**r, "ppo_training": {"skipped": "no sb3"}})
    assert skipped["ppo_vs_sb3"] is None and skipped["ppo_steps_per_s"] is None
