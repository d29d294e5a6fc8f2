"""``python -m analysis.bench`` runs end to end and writes the keys the issue and BENCHMARKS.md rely on.

Timings are never asserted (the machine is shared); only that every figure is there and is a positive
finite number, and that the Markdown tables render from the JSON alone.
"""

from __future__ import annotations

import json
import math

import pytest

from analysis import bench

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
    argv = ["--quick", "--presets", "uncluttered", "--seconds", "0.02", "--repeats", "1"]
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
    # the benchmark's 1,000 particles and one particle per cell of the 64 x 64 map, timed in the same run
    by_n = r["particle"]["by_particles"]
    assert set(by_n) == {"1000", "4096"}
    for row in by_n.values():
        assert all(_positive(row[k]) for k in ("particle_update_ms", "filterpy_loop_ms", "speedup"))
        assert row["fraction_resampled"] == 1.0  # both sides resample every filter at every update
    assert r["particle_vs_filterpy_speedup"] == by_n["1000"]["speedup"]
    assert r["machine"]["cpus"] >= 1 and r["machine"]["torch_threads"] >= 1
    assert r["command"].startswith("python -m analysis.bench --quick")


def test_markdown_renders_from_the_json_with_the_command(report):
    r, md, out = report
    assert md.count("python -m analysis.bench --quick") >= 4  # beside every table
    assert f"{r['vec_env_steps_per_s']['uncluttered']:,.0f}" in md
    for n, row in r["particle"]["by_particles"].items():
        assert f"| {int(n):,} | {row['particle_update_ms']:.3f} | {row['filterpy_loop_ms']:.3f} |" in md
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
        (["--render", "results/bench.json"], "--render needs --markdown"),
    ],
)
def test_bad_arguments_exit_with_a_message(capsys, argv, message):
    with pytest.raises(SystemExit) as err:
        bench.main(argv)
    assert err.value.code == 2
    assert f"python -m analysis.bench: error: {message}" in capsys.readouterr().err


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
