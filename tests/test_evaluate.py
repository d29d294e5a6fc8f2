"""analysis.evaluate: loading exported policies (JSON + safetensors, checksummed), evaluate(), the CLI."""

from __future__ import annotations

import json
from dataclasses import asdict

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs
from agents import common, ppo_gru, pretrained
from agents import ppo_belief as pb
from agents.greedy_belief import GreedyBeliefPolicy
from agents.scripted import ScriptedPolicy
from analysis import evaluate as ev
from analysis import sweep
from envs import drawer_sim as ds
from tactile_bayes.actions import MOVE_DELTAS

KEYS = [
    "agent", "task", "scene", "episodes", "seed", "transition_noise", "observation_noise", "success_rate",
    "mean_reward", "reward_se", "mean_length", "length_se", "steps_per_s", "action_frequency",
    "end_frequency", "contact",
]  # fmt: skip


def _export_belief(tmp_path, task="localization", agent="ppo-belief", seed=0, **arg_values):
    torch.manual_seed(seed)
    args = pb.Args(task=task, **arg_values)
    config = pb.config_from_args(asdict(args), agent)
    model = pb.build_agent(config)
    return model, config, common.export_policy(model, config, tmp_path / f"{agent}-{task}")


def _obs_batch(task="localization", n=3, seed=0):
    env = envs.make_vec(common.TASK_IDS[task], n, filter="uniform")
    obs, _ = env.reset(seed=seed)
    obs, *_ = env.step(np.arange(n) % 4)
    return obs


@pytest.mark.parametrize("task", ["localization", "navigation", "drawer"])
def test_load_policy_round_trips_an_exported_policy(tmp_path, task):
    model, config, path = _export_belief(tmp_path, task)
    for target in (path, path / "config.json"):
        policy = ev.load_policy(target, deterministic=True)
        loaded = policy.model.state_dict()
        assert loaded.keys() == model.state_dict().keys()
        assert all(torch.equal(loaded[k], v) for k, v in model.state_dict().items())
    obs = _obs_batch(task)
    x = pb.obs_to_tensor(obs, config["channels"], config["belief_transform"], "cpu")
    with torch.no_grad():
        expected = model.actor(model.encoder(x)).argmax(-1).numpy()
    batched = policy.act(obs)
    assert batched.dtype == np.int64 and batched.tolist() == expected.tolist()
    single = policy.act({k: v[1] for k, v in obs.items()})  # one environment's observation
    assert isinstance(single, int) and single == expected[1]
    cfg = json.loads((path / "config.json").read_text())
    assert cfg["agent"] == "ppo-belief" and cfg["num_actions"] == (5 if task == "drawer" else 4)


def test_load_policy_round_trips_a_gru_policy_and_its_checkpoint(tmp_path):
    flags = (
        "--total-timesteps 32 --num-envs 2 --num-minibatches 1 --num-steps 16 --eval-every 0 "
        "--final-eval-episodes 1 --no-progress --env-filter uniform"
    )
    out = ppo_gru.main([*flags.split(), "--output-dir", str(tmp_path / "g")])
    exported = ev.load_policy(out["policy_dir"], deterministic=True)
    from_ckpt = ev.load_policy(tmp_path / "g" / "checkpoint.pt", deterministic=True)
    for k, v in exported.model.state_dict().items():
        assert torch.equal(v, from_ckpt.model.state_dict()[k])
    obs = _obs_batch(n=2)
    exported.reset(2)
    from_ckpt.reset(2)
    assert exported.act(obs).tolist() == from_ckpt.act(obs).tolist()
    assert torch.equal(exported.hidden, from_ckpt.hidden) and exported.hidden.abs().sum() > 0


def test_a_tampered_or_mismatched_policy_is_refused_with_a_clear_error(tmp_path):
    _, _, path = _export_belief(tmp_path)
    blob = bytearray((path / "model.safetensors").read_bytes())
    blob[-1] ^= 1
    (path / "model.safetensors").write_bytes(bytes(blob))
    with pytest.raises(ValueError, match="SHA-256"):
        ev.load_policy(path)
    with pytest.raises(FileNotFoundError, match="neither a shipped policy"):
        ev.load_policy(tmp_path / "nowhere")
    if "ppo-belief-localization" not in pretrained.available():
        with pytest.raises(FileNotFoundError, match="not in this installation"):
            ev.load_policy("ppo-belief-localization")
    _, _, nav = _export_belief(tmp_path, "navigation")
    with pytest.raises(ValueError, match=r"no \['goal'\]"):
        ev.load_policy(nav).act(_obs_batch("localization"))


def test_evaluate_runs_exactly_the_requested_episodes_reproducibly():
    env = envs.make_vec("TactileLocalization-v0", 3, filter="uniform", max_steps=4)
    runs = [
        ev.evaluate(ev.RandomBeliefPolicy(4, seed=1), env, episodes=7, seed=5, progress=False)
        for _ in range(2)
    ]
    a, b = runs
    assert a["episodes"] == 7
    assert {k: v for k, v in a.items() if k != "steps_per_s"} == {
        k: v for k, v in b.items() if k != "steps_per_s"
    }
    assert 1 <= a["mean_length"] <= 4 and a["mean_reward"] == pytest.approx(100 * a["success_rate"])
    assert a["reward_se"] is not None and np.isfinite(a["reward_se"])


class _CyclingPolicy:
    """Actions 0, 1, 2, 0, ... (never 3) across rows and steps, each choice recorded."""

    def __init__(self):
        self.chosen = []

    def reset(self, num_envs=1):
        self.n = num_envs

    def act(self, obs):
        k = sum(len(c) for c in self.chosen)
        self.chosen.append(np.arange(k, k + self.n) % 3)
        return self.chosen[-1]


def test_action_frequency_counts_the_episodes_actions_and_not_the_autoreset_steps():
    env = envs.make_vec("TactileLocalization-v0", 2, filter="uniform", max_steps=3)
    pol = _CyclingPolicy()
    res = ev.evaluate(pol, env, episodes=4, seed=3, progress=False)
    env.close()
    # brute force: replay the row-by-row bookkeeping on the recorded choices, counting only steps of an
    # episode (not the autoreset step after a done, not episodes beyond a row's quota)
    env = envs.make_vec("TactileLocalization-v0", 2, filter="uniform", max_steps=3)
    env.reset(seed=3)
    counts, pending, done_eps = np.zeros(4), np.zeros(2, bool), np.zeros(2, int)
    for a in pol.chosen:
        _, _, term, trunc, _ = env.step(a)
        live = ~pending & (done_eps < 2)
        np.add.at(counts, a[live], 1)
        done = (term | trunc) & ~pending
        done_eps += done & (done_eps < 2)
        pending = done
    env.close()
    assert counts.sum() == res["mean_length"] * res["episodes"]
    assert res["action_frequency"] == pytest.approx((counts / counts.sum()).tolist())
    assert res["action_frequency"][3] == 0.0


class _ConstantPolicy:
    def __init__(self, action):
        self.action = action

    def reset(self, num_envs=1, seed=None):
        self.n = num_envs

    def act(self, obs):
        return np.full(np.asarray(obs["depth"]).shape[:-2], self.action, np.int64)


def test_end_frequency_tells_leaving_the_image_from_the_horizon():
    # uniform filter: never a success. Walking north leaves the image within 64 / 5 actions, before the
    # 20-action horizon, so every episode is a failure; the scripted localisation plan never leaves the
    # image, so every one of its episodes is a truncation
    env = envs.make_vec("TactileLocalization-v0", 2, filter="uniform", max_steps=20)
    north = ev.evaluate(_ConstantPolicy(0), env, episodes=4, seed=3, progress=False)
    assert north["end_frequency"] == {"success": 0.0, "failure": 1.0, "truncation": 0.0}
    assert north["mean_length"] <= 13
    planned = ev.evaluate(ScriptedPolicy(env), env, episodes=4, seed=3, progress=False)
    env.close()
    assert planned["end_frequency"] == {"success": 0.0, "failure": 0.0, "truncation": 1.0}
    assert planned["mean_length"] == 20
    # the plan crosses objects on purpose: every one of its episodes touched, all of them truncated
    c = planned["contact"]
    assert c["share_touched"] == 1.0 and c["ends_if_untouched"] is None
    assert c["ends_if_touched"] == planned["end_frequency"] and 1 <= c["mean_first_touch_step"] <= 20


def test_contact_counts_no_touch_on_an_empty_table_and_splits_ends_by_touch():
    # a slab 6 mm tall, below the fingertips (9 mm above the table): seen in the depth image, never touched
    slab = envs.Scene([envs.Primitive("box", (0.1, 0.1, 0.003), (0.0, 0.0))])
    empty = envs.make_vec("TactileLocalization-v0", 2, scene=slab, filter="uniform", max_steps=20)
    res = ev.evaluate(ev.RandomBeliefPolicy(4, seed=1), empty, episodes=6, seed=3, progress=False)
    empty.close()
    assert res["contact"]["share_touched"] == 0.0 and res["contact"]["ends_if_touched"] is None
    assert res["contact"]["ends_if_untouched"] == res["end_frequency"]
    split = ev.contact_summary([0, 3, 0, 1], ["failure", "success", "truncation", "success"])
    assert split["share_touched"] == 0.5 and split["mean_first_touch_step"] == 2.0
    assert split["ends_if_touched"] == {"success": 1.0, "failure": 0.0, "truncation": 0.0}
    assert split["ends_if_untouched"] == {"success": 0.0, "failure": 0.5, "truncation": 0.5}


def test_drawer_evaluation_breaks_success_down_by_handle_type():
    env = envs.make_vec("DrawerOpening-v0", 2, max_steps=3)
    res = ev.evaluate(ev.RandomBeliefPolicy(5, seed=2), env, episodes=12, seed=9, progress=False)
    env.close()
    per = res["success_by_handle"]
    assert set(per) <= set(ds.HANDLE_KINDS) and len(per) >= 2
    assert sum(p["episodes"] for p in per.values()) == 12
    hits = sum(p["success_rate"] * p["episodes"] for p in per.values())
    assert hits == pytest.approx(12 * res["success_rate"])


def test_scripted_drawer_reference_opens_most_drawers_and_random_does_not():
    # the reference reads the truth, so it must open nearly every drawer; a broken plan (wrong lattice
    # point, plan read before the autoreset, a missing GRASP) drops it towards Random-Belief's ~6 %
    env = envs.make_vec("DrawerOpening-v0", 4)
    scripted = ev.evaluate(ScriptedPolicy(env), env, episodes=24, seed=31, progress=False)
    rand = ev.evaluate(ev.RandomBeliefPolicy(5, seed=1), env, episodes=24, seed=31, progress=False)
    env.close()
    assert scripted["success_rate"] >= 0.8 > rand["success_rate"] + 0.4
    assert scripted["episodes"] == 24 and set(scripted["success_by_handle"]) <= set(ds.HANDLE_KINDS)
    single = gym.make("DrawerOpening-v0")
    one = ev.evaluate(ScriptedPolicy(single), single, episodes=4, seed=31, progress=False)
    assert one["success_rate"] >= 0.75


def test_scripted_localisation_reference_touches_its_way_to_a_localised_belief():
    # the plan reads the truth and crosses objects on purpose, so the filter must localise nearly every
    # episode; a plan that leaves the image, misses the objects or is read before the autoreset falls
    # towards Random-Belief's ~25 % (on the whole-image variant; from the table's square Random-Belief
    # already localises about half its episodes, and 16 episodes would not tell the two apart)
    env = envs.make_vec("TactileLocalization-v0", 4, start_margin=0)
    scripted = ev.evaluate(ScriptedPolicy(env), env, episodes=16, seed=31, progress=False)
    rand = ev.evaluate(ev.RandomBeliefPolicy(4, seed=1), env, episodes=16, seed=31, progress=False)
    env.close()
    assert scripted["success_rate"] >= 0.8 > rand["success_rate"] + 0.3
    single = gym.make("TactileLocalization-v0", start_margin=0)
    one = ev.evaluate(ScriptedPolicy(single), single, episodes=2, seed=31, progress=False)
    assert one["episodes"] == 2 and one["success_rate"] >= 0.5


def test_scripted_reference_is_refused_where_no_task_plan_exists(capsys):
    with pytest.raises(SystemExit):
        ev.main("--agent scripted --task navigation --episodes 2 --seed 0 --no-progress".split())
    assert "drawer and localization task only" in capsys.readouterr().err
    with pytest.raises(TypeError, match="DrawerOpening-v0 or TactileLocalization-v0"):
        ScriptedPolicy(object())
    nav = envs.make_vec("TactileNavigation-v0", 1)
    with pytest.raises(TypeError, match="'navigation' task"):
        ScriptedPolicy(nav)
    nav.reset(seed=0)
    with pytest.raises(NotImplementedError, match="no scripted reference"):
        nav.oracle_actions(0)
    nav.close()
    jobs = sweep.build_jobs(["scripted", "greedy-belief"], ["localization", "navigation", "drawer"], [1])
    assert [j.name for j in jobs] == [
        "eval-scripted-localization-scripted-uncluttered-tn0-on0",
        "eval-scripted-drawer-scripted-uncluttered-tn0-on0",
        "eval-greedy-belief-navigation-greedy-uncluttered-tn0-on0",
    ]
    with pytest.raises(SystemExit):
        ev.main("--agent greedy-belief --task drawer --episodes 2 --seed 0 --no-progress".split())


def test_greedy_belief_moves_its_estimate_closest_to_the_goal():
    # brute force: every action's L1 distance from (argmax belief + its 5-pixel move) to the goal
    rng = np.random.default_rng(3)
    belief = rng.random((64, 12, 12)).astype(np.float32)
    goal = np.zeros_like(belief)
    g = rng.integers(0, 12, (64, 2))
    goal[np.arange(64), g[:, 0], g[:, 1]] = 1.0
    actions = GreedyBeliefPolicy(seed=1).act({"belief": belief, "goal": goal})
    for i, a in enumerate(actions):
        est = np.array(np.unravel_index(belief[i].argmax(), belief[i].shape))
        dist = [np.abs(est + 5 * np.array(d) - g[i]).sum() for d in MOVE_DELTAS]
        if min(dist) < np.abs(est - g[i]).sum():
            assert dist[a] == min(dist), (i, a, dist)
    one = GreedyBeliefPolicy(seed=1).act({"belief": belief[0], "goal": goal[0]})
    assert isinstance(one, int) and one == actions[0]
    with pytest.raises(KeyError, match="navigation observation"):
        GreedyBeliefPolicy().act({"belief": belief})


def test_greedy_belief_navigates_better_than_random():
    env = envs.make_vec("TactileNavigation-v0", 4)
    greedy = ev.evaluate(GreedyBeliefPolicy(seed=0), env, episodes=40, seed=77, progress=False)
    rand = ev.evaluate(ev.RandomBeliefPolicy(4, seed=0), env, episodes=40, seed=77, progress=False)
    env.close()
    assert greedy["success_rate"] > rand["success_rate"] + 0.1


def test_evaluate_accepts_a_single_environment_and_a_user_scene(tmp_path):
    _, _, path = _export_belief(tmp_path)
    policy = ev.load_policy(path, seed=3)
    scene = envs.sample_scene("uncluttered", np.random.default_rng(0))
    single = gym.make("TactileLocalization-v0", scene=scene, filter="uniform", max_steps=3)
    res = ev.evaluate(policy, single, episodes=3, seed=2, progress=False, scene="mine")
    assert res["episodes"] == 3 and res["scene"] == "mine" and 1 <= res["mean_length"] <= 3


def test_cli_writes_the_contract_json(tmp_path):
    _, _, path = _export_belief(tmp_path)
    out = tmp_path / "res.json"
    argv = (
        f"--agent ppo-belief --task localization --scene uncluttered --checkpoint {path} --episodes 4 --seed 9 "
        f"--transition-noise 0.05 --observation-noise 0.01 --num-envs 2 --no-progress --json {out}"
    )
    ev.main(argv.split())
    data = json.loads(out.read_text())
    # a tabletop result says its start square; this policy was trained at the env's default
    assert list(data) == [*KEYS[:-1], "start_margin", KEYS[-1]] and data["start_margin"] == 16
    assert data["episodes"] == 4 and data["transition_noise"] == 0.05 and data["agent"] == "ppo-belief"
    with pytest.raises(SystemExit):
        ev.main(
            argv.replace("--agent ppo-belief", "--agent ppo-gru").split()
        )  # wrong agent for these weights
    with pytest.raises(SystemExit):
        ev.main(argv.replace("--episodes 4", "--episodes 0").split())


@pytest.mark.parametrize("name", pretrained.available())
def test_every_shipped_policy_loads_and_acts_on_its_task(name):
    policy = ev.load_policy(name, deterministic=True)
    task = policy.config["task"]
    assert name == f"{policy.config['agent']}-{task}" and policy.config.get("final") is True
    obs = _obs_batch(task, n=2)
    policy.reset(2)
    actions = policy.act(obs)
    assert actions.shape == (2,) and ((actions >= 0) & (actions < policy.config["num_actions"])).all()


def test_a_policy_trained_under_the_exit_boundary_is_evaluated_under_it(tmp_path):
    _, _, path = _export_belief(tmp_path, belief_boundary="exit")
    train_env = common.make_env(pb.Args(belief_boundary="exit"), 1)
    assert train_env.unwrapped.filter.transition.boundary == "exit"
    train_env.close()
    out = tmp_path / "res.json"
    ev.main(f"--agent ppo-belief --task localization --checkpoint {path} --episodes 2 --seed 9 --num-envs 1 "
            f"--no-progress --json {out}".split())  # fmt: skip
    assert json.loads(out.read_text())["belief_boundary"] == "exit"
