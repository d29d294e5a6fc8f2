"""analysis.sweep: job lists, the results tree, skipping finished jobs, resuming killed ones, and Ray."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import pytest

from analysis import sweep
from analysis.evaluate import load_policy

TINY = sweep.Budget(
    total_timesteps=128, num_envs=2, num_steps=16, eval_every=2, eval_episodes=4, final_eval_episodes=4,
    episodes=6, eval_num_envs=2,
)  # fmt: skip
ENV = {**os.environ, **sweep.JOB_ENV}


def test_build_jobs_orders_trains_first_and_rejects_bad_input():
    jobs = sweep.build_jobs(
        ["ppo-belief", "random-belief"], ["localization", "drawer"], [1, 2], ["uncluttered", "mesh"],
        transition_noises=[0.1], observation_noises=[],
    )  # fmt: skip
    kinds = [j.kind for j in jobs]
    assert kinds == sorted(kinds, key=lambda k: k != "train")  # every train job before every eval job
    assert [j.name for j in jobs if j.kind == "train"] == [
        "train-ppo-belief-localization-s1", "train-ppo-belief-localization-s2",
        "train-ppo-belief-drawer-s1", "train-ppo-belief-drawer-s2",
    ]  # fmt: skip
    evals = [j for j in jobs if j.kind == "eval"]
    # localisation: 2 scenes + 1 noise level, per policy; drawer: its own scene + 1 noise level
    assert len(evals) == 2 * 3 + 2 * 2 + 3 + 2
    assert not any(j.task == "drawer" and j.scene == "mesh" for j in evals)
    assert len({j.name for j in jobs}) == len(jobs)
    shipped = sweep.build_jobs(["ppo-gru"], ["navigation"], [1, 2, 3], source="shipped")
    assert [j.name for j in shipped] == ["eval-ppo-gru-navigation-shipped-uncluttered-tn0-on0"]
    with pytest.raises(ValueError, match="unknown agent 'ppo'"):
        sweep.build_jobs(["ppo"], ["localization"], [1])
    with pytest.raises(ValueError, match="transition_noises: expected values in"):
        sweep.build_jobs(["ppo-belief"], ["localization"], [1], transition_noises=[1.5])
    with pytest.raises(SystemExit):
        sweep.main(["--agents", "ppo-belief", "--tasks", "localization", "--episodes", "0"])


def test_local_sweep_resumes_a_killed_run_evaluates_and_skips_finished_jobs(tmp_path):
    results = tmp_path / "sweep"
    run_dir = sweep.train_dir(results, "ppo-belief", "localization", 1)
    # a run "killed" after its first checkpoint: a checkpoint and a non-final policy, no curve
    cmd = sweep.job_command(sweep.Job("train", "ppo-belief", "localization", 1), results, TINY)
    subprocess.run(cmd + ["--checkpoint-every", "2", "--stop-after-updates", "1"], check=True, env=ENV,
                   cwd=sweep.ROOT, capture_output=True)  # fmt: skip
    assert (run_dir / "checkpoint.pt").is_file() and not sweep.final_policy_ok(run_dir / "policy")
    jobs = sweep.build_jobs(["ppo-belief", "random-belief"], ["localization"], [1])
    assert not any(sweep.is_done(j, results, TINY) for j in jobs)

    status = sweep.run_local(jobs, results, TINY, workers=2, progress=False)
    assert set(status.values()) == {"done"} and len(status) == 3
    assert len(list(run_dir.glob("events.out.tfevents.*"))) == 2  # the resumed session wrote its own log
    curve = json.loads((run_dir / "curve.json").read_text())
    assert curve["step"] == sorted(curve["step"]) and curve["step"][-1] >= 100  # the whole run, both sessions
    assert len(curve["wall_s"]) == len(curve["value"]) == len(curve["step"])
    assert all(0.0 <= v <= 1.0 for v in curve["value"])
    assert load_policy(str(run_dir / "policy")).config["final"] is True

    ev = json.loads(sweep.eval_path(results, jobs[1]).read_text())
    assert (ev["agent"], ev["task"], ev["scene"], ev["episodes"], ev["seed"]) == (
        "ppo-belief", "localization", "uncluttered", 6, sweep.EVAL_SEED,
    )  # fmt: skip
    rnd = sweep.eval_path(results, jobs[2])
    assert rnd.parent.name == "random" and json.loads(rnd.read_text())["agent"] == "random-belief"

    mtimes = {p: p.stat().st_mtime_ns for p in results.rglob("*.json")}
    assert set(sweep.run_local(jobs, results, TINY, progress=False).values()) == {"skipped"}
    assert {p: p.stat().st_mtime_ns for p in results.rglob("*.json")} == mtimes

    rnd.write_text("{ not json")  # a broken artefact is not a finished job: it is run again
    assert sweep.run_job(jobs[2], results, TINY) == "done"
    assert json.loads(rnd.read_text())["episodes"] == 6

    # a clone with the curve and the evaluation but without the weights retrains nothing
    (run_dir / "policy" / "model.safetensors").unlink()
    assert not sweep.is_done(jobs[0], results, TINY) and sweep.to_run(jobs, results, TINY) == []
    # ... until an evaluation that needs the policy is missing
    sweep.eval_path(results, jobs[1]).unlink()
    assert sweep.to_run(jobs, results, TINY) == jobs[:2]


def test_finished_jobs_count_only_for_the_budget_asked(tmp_path):
    results = tmp_path / "sweep"
    train, ev = sweep.build_jobs(["ppo-belief"], ["localization"], [1])
    cmd = sweep.job_command(train, results, TINY)
    subprocess.run(cmd + ["--checkpoint-every", "2", "--stop-after-updates", "1"], check=True, env=ENV,
                   cwd=sweep.ROOT, capture_output=True)  # fmt: skip
    longer = dataclasses.replace(TINY, total_timesteps=2 * TINY.total_timesteps)
    # a started run resumes with its own budget, so resuming it under another one is refused, not done
    with pytest.raises(sweep.BudgetMismatch, match=r"--total-timesteps 128 \(this sweep asks --total-timesteps 256\)"):
        sweep.run_job(train, results, longer)
    assert sweep.run_local([train, ev], results, TINY, progress=False) == {
        train.name: "done",
        ev.name: "done",
    }
    curve = json.loads((sweep.train_dir(results, "ppo-belief", "localization", 1) / "curve.json").read_text())
    assert (curve["total_timesteps"], curve["num_envs"], curve["num_steps"]) == (128, 2, 16)
    assert curve["bootstrap_truncation"] is TINY.bootstrap_truncation
    # the horizon's scoring is part of the budget: a tree does not mix the two
    other = dataclasses.replace(TINY, bootstrap_truncation=not TINY.bootstrap_truncation)
    said = {True: "--bootstrap-truncation", False: "--no-bootstrap-truncation"}
    with pytest.raises(sweep.BudgetMismatch, match=rf"{said[TINY.bootstrap_truncation]} \(this sweep asks "
                                                   rf"{said[other.bootstrap_truncation]}\)"):  # fmt: skip
        sweep.to_run([train, ev], results, other)
    assert said[other.bootstrap_truncation] in sweep.job_command(
        sweep.build_jobs(["ppo-belief"], ["localization"], [2])[0], results, other
    )
    # a finished run on another budget is neither skipped nor trained over
    with pytest.raises(sweep.BudgetMismatch, match="another --results"):
        sweep.to_run([train, ev], results, longer)
    with pytest.raises(SystemExit) as exit_info:  # one line and status 2 from the command line
        sweep.main(["--agents", "ppo-belief", "--tasks", "localization", "--results", str(results),
                    "--total-timesteps", "256", "--num-envs", "2", "--num-steps", "16", "--dry-run"])  # fmt: skip
    assert exit_info.value.code == 2
    # an evaluation counts for as many episodes as it ran or fewer, and only at its own seed
    assert sweep.is_done(ev, results, dataclasses.replace(TINY, episodes=TINY.episodes - 1))
    assert not sweep.is_done(ev, results, dataclasses.replace(TINY, episodes=TINY.episodes + 1))
    assert not sweep.is_done(ev, results, dataclasses.replace(TINY, eval_seed=TINY.eval_seed + 1))
    more = dataclasses.replace(TINY, episodes=TINY.episodes + 2)
    assert sweep.to_run([train, ev], results, more) == [ev]
    assert sweep.run_job(ev, results, more) == "done"
    assert json.loads(sweep.eval_path(results, ev).read_text())["episodes"] == TINY.episodes + 2


def test_ray_backend_on_a_local_instance_matches_the_local_backend(tmp_path):
    try:
        import ray
    except ImportError:
        pytest.skip('Ray is not installed (pip install -e ".[ray]"): the Ray backend is untested here')
    jobs = sweep.build_jobs(["random-belief"], ["localization", "drawer"], [1])
    local, remote = tmp_path / "local", tmp_path / "ray"
    sweep.run_local(jobs, local, TINY, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {**sweep.JOB_ENV, "PYTHONPATH": str(sweep.ROOT)}})  # fmt: skip
    try:
        status = sweep.run_ray(jobs, remote, TINY, progress=False)
    finally:
        ray.shutdown()
    assert set(status.values()) == {"done"} and len(status) == 2
    for job in jobs:
        a = json.loads(sweep.eval_path(local, job).read_text())
        b = json.loads(sweep.eval_path(remote, job).read_text())
        a.pop("steps_per_s"), b.pop("steps_per_s")
        assert a == b  # same seed, same episodes, whichever backend ran them


def test_sweep_cli_dry_run_lists_jobs(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "analysis.sweep", "--agents", "random-belief", "--tasks", "navigation",
         "--scenes", "uncluttered", "cluttered", "--results", str(tmp_path), "--dry-run"],
        check=True, capture_output=True, text=True, env=ENV, cwd=sweep.ROOT,
    ).stdout.split("\n")  # fmt: skip
    assert out[:2] == [
        "todo  eval-random-belief-navigation-random-uncluttered-tn0-on0",
        "todo  eval-random-belief-navigation-random-cluttered-tn0-on0",
    ]


def test_the_documented_command_line_and_the_evaluation_argv_it_builds_parse(tmp_path):
    import tyro

    from analysis import evaluate

    argv = (
        "--agents ppo-gru --tasks localization --seeds 1 --scenes uncluttered cluttered mesh --total-timesteps 1000000 "
        "--eval-every 50 --eval-episodes 64 --final-eval-episodes 500 --episodes 10000 --no-progress "
        f"--results {tmp_path}"
    ).split()  # REPRODUCTION.md's PPO-GRU run
    args = tyro.cli(sweep.Args, args=argv)
    assert args.budget == sweep.Budget(total_timesteps=1_000_000, eval_every=50, final_eval_episodes=500)
    assert not args.progress and args.results == tmp_path
    jobs = sweep.check_args(args)
    assert [j.name for j in jobs] == ["train-ppo-gru-localization-s1"] + [
        f"eval-ppo-gru-localization-s1-{s}-tn0-on0" for s in ("uncluttered", "cluttered", "mesh")
    ]
    job = sweep.Job("eval", "ppo-gru", "localization", 1, "mesh", 0.1, 0.0)
    ev = tyro.cli(evaluate.Args, args=sweep.job_command(job, tmp_path, args.budget)[3:])  # after python -m x
    assert (ev.agent, ev.task, ev.scene, ev.transition_noise, ev.episodes) == (
        "ppo-gru",
        "localization",
        "mesh",
        0.1,
        10_000,
    )
    assert ev.seed == sweep.EVAL_SEED and not ev.progress and ev.json == str(sweep.eval_path(tmp_path, job))
    assert ev.checkpoint == str(sweep.train_dir(tmp_path, "ppo-gru", "localization", 1) / "policy")


def test_the_start_margin_reaches_every_tabletop_job_and_a_tree_at_another_margin_is_refused(tmp_path):
    jobs = sweep.build_jobs(("ppo-belief", "random-belief"), ("localization", "drawer"), (1,), ("uncluttered",))
    budget = sweep.Budget(start_margin=0)
    for job in jobs:
        cmd = sweep.job_command(job, tmp_path, budget)
        if job.task == "drawer":
            assert "--start-margin" not in cmd
        else:
            assert cmd[cmd.index("--start-margin") + 1] == "0", cmd
    # a run recorded before the option existed trained on the whole image: margin 0
    old = {"task": "localization", "total_timesteps": 200_000, "num_envs": 8, "num_steps": 64}
    sweep.check_training_budget(old, budget, tmp_path)
    with pytest.raises(sweep.BudgetMismatch, match=r"--start-margin 0 \(this sweep asks --start-margin 16\)"):
        sweep.check_training_budget(old, sweep.Budget(), tmp_path)
    sweep.check_training_budget({**old, "task": "drawer"}, sweep.Budget(), tmp_path)  # the drawer has none
    ev = next(j for j in jobs if j.kind == "eval" and j.task == "localization" and j.agent == "random-belief")
    path = sweep.eval_path(tmp_path, ev)
    path.parent.mkdir(parents=True)
    path.write_text('{"task": "localization", "mean_reward": 50.0, "seed": 3000000000, "episodes": 10000}')
    assert sweep.is_done(ev, tmp_path, sweep.Budget(start_margin=0, eval_seed=3000000000))
    with pytest.raises(sweep.BudgetMismatch, match="--start-margin 0"):
        sweep.is_done(ev, tmp_path, sweep.Budget(eval_seed=3000000000))
