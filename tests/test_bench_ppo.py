"""analysis.bench_ppo: the SB3 VecEnv adapter, PPO-Belief's network in SB3, and the benchmark's JSON.

Speed is not asserted (it is a measurement, see BENCHMARKS.md); what is tested is that the comparison
is a fair one: the adapter behaves exactly as SB3's own reference VecEnv does over the same
environments, and the SB3 policy is PPO-Belief's network."""

from __future__ import annotations

import json

import numpy as np
import pytest

from analysis import bench_ppo

ENV_ID = "TactileLocalization-v0"
KEYS = ["depth", "belief"]


def same(a, b):
    """Equal up to float32 rounding: the batched belief filter (B = 2) and two single ones (B = 1) do not
    round alike (relative differences ~1e-5 seen)."""
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-9)


def test_missing_sb3_names_the_extra(monkeypatch, capsys):
    from tactile_bayes.cli import EXIT_USER_ERROR, call

    monkeypatch.setattr(bench_ppo, "SB3_AVAILABLE", False)
    with pytest.raises(bench_ppo.SB3MissingError, match=r'pip install -e "\.\[sb3\]"') as err:
        bench_ppo.ppo_throughput(updates=1)
    assert isinstance(err.value, ImportError)  # what analysis.bench catches to skip the benchmark
    with pytest.raises(SystemExit) as exit_:
        call(bench_ppo.main, bench_ppo.Args(quick=True), prog="bench_ppo")
    assert exit_.value.code == EXIT_USER_ERROR
    assert ".[sb3]" in capsys.readouterr().err
    skipped = bench_ppo.bench_section(quick=True, log=lambda s: None)  # what analysis.bench --sb3 records
    assert set(skipped) == {"skipped"} and ".[sb3]" in skipped["skipped"]
    md = "\n".join(bench_ppo.markdown_lines(skipped))
    assert "Not measured" in md and ".[sb3]" in md


def test_adapter_matches_sb3_dummy_vec_env():
    """SB3's DummyVecEnv over two single environments is SB3's reference for VecEnv semantics (same-step
    reset, ``terminal_observation``, ``TimeLimit.truncated``); the adapter over the batched env must give
    the same observations, rewards, dones and infos for the same seeds and actions."""
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3.common.env_checker import check_env
    from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan

    import envs

    check_env(
        gym.make(ENV_ID, max_steps=6), warn=False
    )  # the reference's own environments pass SB3's checker

    # a short horizon, so that episodes end both ways (terminated and truncated) within the test
    vec = envs.make_vec(ENV_ID, 2, autoreset_mode="same_step", max_steps=6)
    ours = VecCheckNan(bench_ppo.SB3VecEnv(vec, KEYS), raise_exception=True)
    ref = DummyVecEnv([lambda: gym.make(ENV_ID, max_steps=6), lambda: gym.make(ENV_ID, max_steps=6)])
    assert ours.num_envs == ref.num_envs == 2
    assert ours.action_space == ref.action_space
    assert set(ours.observation_space.spaces) == set(KEYS)
    for k in KEYS:
        assert ours.observation_space[k] == ref.observation_space[k]
    ours.seed(7)
    ref.seed(7)
    o, r = ours.reset(), ref.reset()
    for k in KEYS:
        same(o[k], r[k])
    rng = np.random.default_rng(0)
    ends = truncations = 0
    for _ in range(40):
        actions = rng.integers(0, 4, size=2)
        o, rew, done, info = ours.step(actions)
        ro, rrew, rdone, rinfo = ref.step(actions)
        assert set(o) == set(KEYS)
        for k in KEYS:
            assert o[k].shape == (2, 64, 64)
            same(o[k], ro[k])
        np.testing.assert_array_equal(rew, rrew)
        np.testing.assert_array_equal(done, rdone)
        assert done.dtype == np.bool_
        for i in range(2):
            assert bool(info[i]["is_success"]) == bool(rinfo[i]["is_success"])
            if done[i]:
                ends += 1
                assert info[i]["TimeLimit.truncated"] == rinfo[i]["TimeLimit.truncated"]
                truncations += info[i]["TimeLimit.truncated"]
                for k in KEYS:
                    same(info[i]["terminal_observation"][k], rinfo[i]["terminal_observation"][k])
            else:
                assert "terminal_observation" not in info[i]
    assert ends > truncations > 0, (ends, truncations)
    ours.close()
    ref.close()


def test_bad_settings_are_named():
    pytest.importorskip("stable_baselines3")
    with pytest.raises(ValueError, match="eval_every"):
        bench_ppo.ppo_throughput(updates=1, eval_every=3)
    with pytest.raises(ValueError, match="updates"):
        bench_ppo.ppo_throughput(updates=0)


def test_adapter_rejects_next_step_autoreset():
    pytest.importorskip("stable_baselines3")
    import envs

    vec = envs.make_vec(ENV_ID, 2)  # gymnasium's default, next-step autoreset
    with pytest.raises(ValueError, match="same_step"):
        bench_ppo.SB3VecEnv(vec, KEYS)
    with pytest.raises(ValueError, match="no observation"):
        bench_ppo.SB3VecEnv(envs.make_vec(ENV_ID, 2, autoreset_mode="same_step"), ["depth", "goal"])
    vec.close()


@pytest.mark.parametrize("task", ["localization", "navigation"])
def test_sb3_policy_is_ppo_belief_network(task):
    pytest.importorskip("stable_baselines3")
    net = bench_ppo.compare_networks(task)
    print(f"{task}: PPO-Belief {net['ppo_belief_parameters']} parameters, SB3 {net['sb3_parameters']}")
    assert net["ppo_belief_parameters"] == net["sb3_parameters"] > 500_000
    assert net["ppo_belief_logits_shape"] == net["sb3_logits_shape"] == [5, 4]
    assert net["ppo_belief_value_shape"] == [5] and net["sb3_value_shape"] == [5, 1]
    assert net["same_outputs_with_same_weights"]
    assert net["channels"] == (["depth", "belief", "goal"] if task == "navigation" else ["depth", "belief"])


def test_sb3_policy_differs_when_weights_differ():
    """The output comparison can fail: a freshly initialised SB3 policy is not the copied network."""
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    import torch

    from agents import ppo_belief

    space = gym.spaces.Dict({c: gym.spaces.Box(0.0, 1.0, (64, 64), np.float32) for c in KEYS})
    torch.manual_seed(0)
    agent = ppo_belief.Agent(2, 4)
    torch.manual_seed(1)
    policy = bench_ppo.make_sb3_policy(space, gym.spaces.Discrete(4), KEYS)
    obs = {c: torch.rand(3, 64, 64) for c in KEYS}
    with torch.no_grad():
        before = policy.predict_values(obs).squeeze(-1)
        bench_ppo.copy_agent_into_sb3(agent, policy)
        after = policy.predict_values(obs).squeeze(-1)
        x = ppo_belief.obs_to_tensor(obs, KEYS, "max", "cpu")
        expected = agent.get_value(x)
    assert not torch.allclose(before, expected)
    torch.testing.assert_close(after, expected)


def test_quick_json_has_the_keys(tmp_path):
    pytest.importorskip("stable_baselines3")
    path = tmp_path / "bench_ppo.json"
    args = bench_ppo.Args(quick=True, num_envs=2, num_steps=16, json=path)
    result = bench_ppo.main(args)
    on_disk = json.loads(path.read_text())
    assert on_disk == json.loads(json.dumps(result))
    for key in (
        "ppo_belief_sps",
        "sb3_ppo_sps",
        "ppo_vs_sb3_speedup",
        "median_paired_speedup",
        "paired_speedups",
        "ppo_belief_sps_incl_autoreset",
        "profile_median_s_per_iteration",
        "hyperparameters",
        "sb3_hyperparameters",
        "network",
        "machine",
        "command",
        "iterations",
    ):
        assert key in on_disk, key
    assert on_disk["ppo_belief_sps"] > 0 and on_disk["sb3_ppo_sps"] > 0
    assert on_disk["ppo_belief_sps_incl_autoreset"] >= on_disk["ppo_belief_sps"]
    assert on_disk["ppo_vs_sb3_speedup"] == pytest.approx(
        on_disk["ppo_belief_sps"] / on_disk["sb3_ppo_sps"], rel=1e-3
    )
    assert on_disk["hyperparameters_match"]
    hp = on_disk["hyperparameters"]
    assert (hp["num_envs"], hp["num_steps"], hp["minibatch_size"]) == (2, 16, 8)
    assert {k: hp[k] for k in on_disk["sb3_hyperparameters"]} == on_disk["sb3_hyperparameters"]
    assert on_disk["network"]["ppo_belief_parameters"] == on_disk["network"]["sb3_parameters"]
    assert len(on_disk["iterations"]["ppo_belief"]) == len(on_disk["iterations"]["sb3"]) == 2
    assert on_disk["machine"]["torch_threads"] == 1 and on_disk["machine"]["stable_baselines3"]
    assert on_disk["ppo_belief_cpu_sps"] > 0 and on_disk["sb3_ppo_cpu_sps"] > 0
    md = "\n".join(bench_ppo.markdown_lines(on_disk))
    assert f"{on_disk['ppo_belief_sps']:.1f}" in md and f"{on_disk['sb3_ppo_sps']:.1f}" in md
    assert f"{on_disk['ppo_vs_sb3_speedup']:.2f}x" in md


def test_each_agent_trains_with_its_own_thread_setting_in_its_own_turns():
    """The agents take turns in threads of one process, and torch's thread count is partly process-wide:
    at every env step of each agent's rollout its own setting holds, never the other's."""
    pytest.importorskip("stable_baselines3")
    import torch

    before = torch.get_num_threads()
    result = bench_ppo.ppo_throughput(
        updates=2,
        warmup=0,
        num_envs=2,
        num_steps=8,
        torch_threads=1,
        update_threads=2,
        sb3_threads=2,
        log=lambda s: None,
    )
    assert torch.get_num_threads() == before
    assert result["threads"]["ppo_belief_rollout"] == 1 and result["threads"]["ppo_belief_update"] == 2
    assert result["threads"]["sb3"] == 2 and result["threads"]["process_default"] == before
    assert result["threads_seen_in_rollouts"] == {"ppo_belief": [1], "sb3": [2]}
    assert result["ppo_belief_channels_last"] is True
    md = "\n".join(bench_ppo.markdown_lines(result))
    assert "PPO-Belief 1 in its rollout and 2 in each of its update's 2 shard threads" in md
    assert "SB3 2 throughout" in md and result["threads"]["ppo_belief_update_shards"] == 2


def test_bench_section_keeps_sb3_at_its_faster_thread_count(monkeypatch):
    """SB3 at whichever thread count is faster for it; then PPO-Belief's one-thread update against SB3
    at that count (the fake stands in for the timed runs: the selection is what is tested)."""
    calls = []

    def fake(updates, sb3_threads, log, update_shards=None):
        calls.append((sb3_threads, update_shards))
        sb3 = {1: 300.0, 2: 350.0}.get(sb3_threads, 320.0)
        ppo = 400.0 if update_shards is None else 330.0
        return {"ppo_belief_sps": ppo, "sb3_ppo_sps": sb3, "ppo_vs_sb3_speedup": ppo / sb3,
                "profile_median_s_per_iteration": {}, "threads": {"sb3": sb3_threads}}  # fmt: skip

    monkeypatch.setattr(bench_ppo, "ppo_throughput", fake)
    monkeypatch.setattr(bench_ppo.os, "cpu_count", lambda: 2)
    out = bench_ppo.bench_section(quick=True, log=lambda s: None)
    assert calls == [(1, None), (2, None), (2, 1)]
    assert out["threads"]["sb3"] == 2 and out["sb3_sps_by_threads"] == {"1": 300.0, "2": 350.0}
    assert out["one_shard"]["ppo_belief_sps"] == 330.0
