"""Reported success agrees with the reward, on every kind of episode end, and ``evaluate`` counts both.

Every success rate of the paper's tables is ``info["is_success"]`` at an episode's end, read by
``analysis.evaluate``; the reward is what training optimises. Scripted episodes of localisation,
navigation and the drawer end each way (success, leaving the image, a failed grasp, the horizon, a MuJoCo
instability) and, on each, ``is_success`` must be true exactly when the episode's reward is 1:

* the rewards are binary and come on the last step only (reward 1 and ``terminated`` on success, 0
  otherwise), so the episodic reward is 0 or 1 and ``evaluate``'s ``success_rate`` equals the mean
  episodic reward, i.e. its ``mean_reward / 100`` (``mean_reward`` is reported x 100, as a percentage);
* an episode that leaves the image is never a success, even when the belief's argmax (localisation) is
  within 1 pixel of the hand or the goal (navigation) within 3;
* a sim error ends the episode truncated with reward 0 and no success, also right after a reset whose
  state already looks like a success (localisation: the estimate on the start pixel; navigation: the
  goal drawn at the start), which is not judged before the first action.

The localisation belief is a :class:`PinnedFilter`, a real ``tactile_bayes.Filter`` whose argmax the
script puts where it wants it; the truth comes from the env's own ``info["pixel"]``. A MuJoCo instability
is made as ``tests/test_envs_api.py`` makes it: negative finger damping in the episode's model (restored
after the step). Navigation goals next to the image edge that only a hand leaving the image comes within
3 of are set through the task's ``place_goal`` hook: with the registered goals and no transition noise
that takes a start near both the edge and its goal, too rare to script by seed.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import VectorWrapper

import envs

# the production code under test (gathered here to repoint if it moves)
from analysis.evaluate import evaluate
from envs.tasks.navigation import NavigationTask
from tactile_bayes import Filter
from tactile_bayes.actions import EAST, MOVE_DELTAS, NORTH, SOUTH, WEST

N = 64
GRASP = 4
REVERSE = {NORTH: SOUTH, SOUTH: NORTH, EAST: WEST, WEST: EAST}
IDS = {
    "localization": "TactileLocalization-v0",
    "navigation": "TactileNavigation-v0",
    "drawer": "DrawerOpening-v0",
}
MAX_STEPS = {"localization": 8, "navigation": 8, "drawer": 12}


class PinnedFilter(Filter):
    """A belief that is a point mass wherever ``targets[i]`` says (uniform where it is ``(-1, -1)``).

    The script sets ``targets`` before a step for the belief after it; a reset row starts uniform, or at
    ``reset_targets[i]`` when the script set one. Steps change nothing, so every row is left as it is."""

    supports_active = True

    def __init__(self):
        self.observation_model = None
        self.targets = np.full((1, 2), -1)
        self.reset_targets: dict[int, np.ndarray] = {}

    def _start(self, image, rows):
        self.image = torch.as_tensor(image)
        if len(self.targets) != self.image.shape[0]:
            self.targets = np.full((self.image.shape[0], 2), -1)
        for i in rows:
            self.targets[i] = self.reset_targets.pop(i, (-1, -1))

    def reset(self, image, prior=None):
        self._start(image, range(torch.as_tensor(image).shape[0]))
        return self

    def reset_rows(self, rows, images, prior=None):
        self._start(images, rows)

    def predict(self, action):
        return self

    def update(self, observation, action):
        return self

    @property
    def log_belief(self) -> torch.Tensor:
        b, h, w = self.image.shape
        lb = torch.full((b, h, w), -float(np.log(h * w)))
        for i, (r, c) in enumerate(self.targets):
            if r >= 0:
                lb[i] = -torch.inf
                lb[i, min(int(r), h - 1), min(int(c), w - 1)] = 0.0
        return lb


# -- geometry of the scripts ----------------------------------------------------------------------------


def land(p, a):
    return np.asarray(p) + 5 * np.array(MOVE_DELTAS[a])


def on_image(p) -> bool:
    return bool(0 <= p[0] < N and 0 <= p[1] < N)


def toward_centre(p) -> int:
    r, c = int(p[0]), int(p[1])
    if abs(r - N / 2) >= abs(c - N / 2):
        return SOUTH if r < N / 2 else NORTH
    return EAST if c < N / 2 else WEST


def far_from(p) -> np.ndarray:
    """An on-image pixel at L1 8 from the on-image pixel ``p`` (no success for localisation)."""
    q = np.clip(p, 0, N - 1)
    return q + np.where(q < N // 2, 4, -4)


def exit_direction(p) -> int:
    """The direction that leaves the image soonest, preferring an exit exactly one pixel past the edge."""

    def cost(a):
        q, k = np.asarray(p), 0
        while on_image(q):
            q, k = land(q, a), k + 1
        past = int(max(-q.min(), q.max() - (N - 1)))
        return (past != 1, k)

    return min((NORTH, SOUTH, EAST, WEST), key=cost)


def toward_goal(p, g) -> int:
    d = np.asarray(g) - np.asarray(p)
    order = np.argsort(-np.abs(d))
    for axis in order:
        a = (SOUTH if d[0] > 0 else NORTH) if axis == 0 else (EAST if d[1] > 0 else WEST)
        if d[axis] != 0 and on_image(land(p, a)):
            return a
    return toward_centre(p)


# -- what the envs return, recorded (the same stream evaluate reads) ----------------------------------


def _row(info: dict, i: int) -> dict:
    """Sub-environment ``i``'s entries of a batched info dict (those its ``_key`` mask marks)."""
    return {k: np.asarray(v)[i] for k, v in info.items() if not k.startswith("_") and info[f"_{k}"][i]}


class Recorder:
    """Per sub-environment, the episodes as they happened: rewards, length, final info, end."""

    def __init__(self, n):
        self.n = n
        self.episodes = [[] for _ in range(n)]
        self.start()

    def start(self):
        self.rewards = [[] for _ in range(self.n)]
        self.pending = np.zeros(self.n, bool)  # the next step is the autoreset step
        self.fresh = np.ones(self.n, bool)  # the next step is an episode's first

    def record(self, r, term, trunc, rows: list[dict]):
        for i in range(self.n):
            if self.pending[i]:  # the autoreset step: no transition
                assert r[i] == 0.0 and not term[i] and not trunc[i]
                continue
            self.rewards[i].append(float(r[i]))
            if term[i] or trunc[i]:
                self.episodes[i].append(
                    {
                        "rewards": self.rewards[i],
                        "term": bool(term[i]),
                        "trunc": bool(trunc[i]),
                        "info": rows[i],
                    }
                )
                self.rewards[i] = []
        self.fresh = self.pending.copy()
        self.pending = np.asarray(term, bool) | np.asarray(trunc, bool)


class VectorTap(VectorWrapper):
    def __init__(self, env):
        super().__init__(env)
        self.raw = env
        self.rec = Recorder(env.num_envs)
        self.rows = None

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.rec.start()
        self.rows = [_row(info, i) for i in range(self.num_envs)]
        return obs, info

    def step(self, actions):
        obs, r, term, trunc, info = self.env.step(actions)
        self.rows = [_row(info, i) for i in range(self.num_envs)]
        self.rec.record(r, term, trunc, self.rows)
        return obs, r, term, trunc, info

    def oracle_actions(self, i):
        return self.raw.oracle_actions(i)


def unstable_step(env: gym.Env, action):
    """``env.step(action)`` with the fingers' damping negative (energy-injecting): MuJoCo blows up."""
    m = env.unwrapped.model
    idx = [m.joint(f"finger{i}_hinge").dofadr[0] for i in range(2)]
    saved = m.dof_damping[idx].copy()
    m.dof_damping[idx] = -50.0
    try:
        return env.step(action)
    finally:
        m.dof_damping[idx] = saved


class SingleTap(gym.Wrapper):
    """A single env whose episodes are seeded ``seed + k`` and scripted by ``kinds[k % len(kinds)]``.

    ``"sim_error_at_start"``: the reset state looks like a success (localisation: the pinned belief on the
    start pixel, found by resetting the same seed twice; navigation: the goal on the start pixel) and
    the first action is unstable."""

    def __init__(self, env, kinds, filt, goals):
        super().__init__(env)
        self.kinds, self.filt, self.goals = kinds, filt, goals
        self.rec = Recorder(1)
        self.k, self.seed, self.break_next = -1, 0, False

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.seed, self.k = seed, -1
        self.k += 1
        self.kind = self.kinds[self.k % len(self.kinds)]
        s = self.seed + self.k
        task = self.env.unwrapped.task_name
        if self.kind == "sim_error_at_start" and task == "localization":
            _, info = self.env.reset(seed=s)
            self.filt.reset_targets[0] = info["pixel"]
        if self.kind == "sim_error_at_start" and task == "navigation":
            self.goals.mode = "start"
        try:
            obs, info = self.env.reset(seed=s)
        finally:
            self.goals.mode = "edge"
        if self.kind == "sim_error_at_start" and task != "drawer":
            assert info["is_success"]  # what the reset looks like; not judged before an action
        self.rows = [info]
        self.rec.start()
        return obs, info

    def step(self, action):
        if self.break_next:
            self.break_next = False
            out = unstable_step(self.env, action)
            assert "sim_error" in out[4], out[4]
        else:
            out = self.env.step(action)
        self.rows = [out[4]]
        self.rec.record([out[1]], [out[2]], [out[3]], self.rows)
        return out

    def oracle_actions(self, i):
        return self.env.unwrapped.oracle_actions()


class GoalPlan:
    """Replaces navigation goals through the task's ``place_goal`` hook: ``"edge"`` puts the goal of a
    start with a coordinate 4 (mod 5) on the image's edge pixel next to where walking straight out of
    the image leaves it (1 pixel past the edge, 4 from the last pixel on the image: only leaving comes
    within 3); ``"start"`` puts it on the start pixel (one of the registered goals)."""

    mode = "edge"

    def install(self, monkeypatch):
        original = NavigationTask.place_goal
        plan = self

        def place_goal(task, core, row, rng):
            original(task, core, row, rng)
            r, c = (int(v) for v in row.pixel)
            if plan.mode == "start":
                row.goal = row.pixel.copy()
            elif plan.mode == "edge" and (r % 5 == 4 or c % 5 == 4):
                edge = 0 if (r if r % 5 == 4 else c) < N // 2 else N - 1
                row.goal = np.array([edge, c] if r % 5 == 4 else [r, edge], dtype=np.int64)

        monkeypatch.setattr(NavigationTask, "place_goal", place_goal)


# -- the script ---------------------------------------------------------------------------------------

KINDS = ("success", "leave", "horizon", "grasp_fail")


class Script:
    """A policy for ``evaluate``: ``reset(num_envs)``, ``act(obs, episode_start)``. Each episode gets a
    plan (success, leaving the image, the horizon, a failed grasp, a sim error) from the env's info;
    actions follow the true pixel, and for localisation the pinned belief is set before every step."""

    def __init__(self, task, tap, filt, seed=0, kinds=KINDS):
        self.task, self.tap, self.filt = task, tap, filt
        self.rng = np.random.default_rng(seed)
        self.kinds = [k for k in kinds if k != "grasp_fail" or task == "drawer"]
        self.plans = []

    def reset(self, num_envs=1):
        self.plans = [None] * int(num_envs)

    def act(self, obs, episode_start=None):
        n = len(self.plans)
        out = np.zeros(n, np.int64)
        for i in range(n):
            if self.tap.rec.pending[i]:
                continue  # the autoreset step ignores the action
            info = self.tap.rows[i]
            # episode starts as the recorded stream shows them (not evaluate's episode_start, so that an
            # accounting bug in evaluate cannot change the episodes)
            if self.plans[i] is None or self.tap.rec.fresh[i]:
                self.plans[i] = self.plan(i, info)
            out[i] = self.action(i, info)
        return out

    def plan(self, i, info):
        kind = getattr(self.tap, "kind", None) or self.kinds[int(self.rng.integers(len(self.kinds)))]
        p = info["pixel"]
        a = toward_centre(p)
        plan = {"kind": kind, "j": 0, "k": int(self.rng.integers(0, 3)), "bounce": (a, REVERSE[a])}
        plan["exit"] = exit_direction(p)
        if kind == "sim_error_at_start":
            plan["kind"], plan["k"] = "sim_error", 0
        if kind == "success" and self.task == "drawer":
            plan["oracle"] = list(self.tap.oracle_actions(i))
        return plan

    def action(self, i, info):
        plan, p = self.plans[i], np.asarray(info["pixel"])
        j, kind = plan["j"], plan["kind"]
        plan["j"] += 1
        a = plan["bounce"][j % 2]
        if kind == "success" and self.task == "drawer":
            a = plan["oracle"].pop(0) if plan["oracle"] else GRASP
        elif kind == "success" and self.task == "navigation":
            a = toward_goal(p, info["goal"])
        elif kind == "success" and j >= plan["k"]:  # localisation: localised on this step
            a = toward_centre(p)
        elif kind == "leave":
            a = plan["exit"]
        elif kind == "grasp_fail" and j >= plan["k"]:
            a = GRASP
        elif kind == "sim_error" and j == plan["k"]:
            self.tap.break_next = True
            if self.task == "drawer" and plan["k"] % 2:
                a = GRASP
        if self.task == "localization" and a != GRASP:
            q = land(p, a)
            if kind == "success" and j >= plan["k"]:
                offset = [(0, 0), (1, 0), (0, -1), (-1, 0), (0, 1)][int(self.rng.integers(5))]
                target = np.clip(q + offset, 0, N - 1)  # clipping towards q keeps L1 <= 1
            elif not on_image(q):
                target = np.clip(q, 0, N - 1)  # the belief says "on the edge, next to you"
            else:
                target = far_from(q)
            self.filt.targets[i] = target
        return a


# -- the checks ---------------------------------------------------------------------------------------


def end_kind(ep) -> str:
    info, reward = ep["info"], sum(ep["rewards"])
    if "sim_error" in info:
        return "sim_error"
    if not on_image(info["pixel"]):
        return "left"
    if reward == 1.0:
        return "success"
    return "failure" if ep["term"] else "horizon"


def check_episodes(task, episodes):
    """Every episode's success against its reward; returns the ends counted by kind."""
    ends = {k: 0 for k in ("success", "left", "horizon", "sim_error", "failure")}
    edge_calls = 0
    for ep in episodes:
        info, rewards = ep["info"], ep["rewards"]
        total = sum(rewards)
        assert total in (0.0, 1.0) and all(r == 0.0 for r in rewards[:-1]), rewards
        where = {k: info[k].tolist() for k in ("pixel", "estimate", "goal") if k in info}
        assert bool(info["is_success"]) == (total == 1.0), (
            f"{end_kind(ep)} end: is_success {bool(info['is_success'])} with episodic reward {total} {where}"
        )
        kind = end_kind(ep)
        ends[kind] += 1
        if kind == "success":
            assert ep["term"]
        if kind == "left":
            assert ep["term"] and not info["is_success"] and total == 0.0
            if task == "localization":
                edge_calls += int(np.abs(info["estimate"] - info["pixel"]).sum() <= 1)
            if task == "navigation":
                edge_calls += int(np.abs(info["goal"] - info["pixel"]).sum() <= 3)
        if kind == "sim_error":
            assert ep["trunc"] and not ep["term"] and total == 0.0 and not info["is_success"]
    return ends, edge_calls


def check_evaluation(result, episodes):
    """``evaluate``'s summary against the recorded episodes it should have counted."""
    rewards = np.array([sum(ep["rewards"]) for ep in episodes])
    success = np.array([bool(ep["info"]["is_success"]) for ep in episodes])
    lengths = [len(ep["rewards"]) for ep in episodes]
    assert result["episodes"] == len(episodes), "episodes"
    assert result["success_rate"] == pytest.approx(success.mean(), abs=1e-12), "success_rate vs is_success"
    assert result["success_rate"] == pytest.approx(rewards.mean(), abs=1e-12), (
        "success_rate vs episodic reward"
    )
    assert result["success_rate"] == pytest.approx(result["mean_reward"] / 100, abs=1e-12), (
        "mean_reward / 100"
    )
    assert result["mean_length"] == pytest.approx(np.mean(lengths), abs=1e-12), "mean_length"
    kinds = [end_kind(ep) for ep in episodes]
    ends = {
        "success": kinds.count("success"),
        "failure": kinds.count("left") + kinds.count("failure"),
        "truncation": kinds.count("horizon") + kinds.count("sim_error"),
    }
    expected = {k: v / len(episodes) for k, v in ends.items()}
    assert result["end_frequency"] == pytest.approx(expected, abs=1e-12), (
        f"end_frequency, expected {expected}"
    )


@pytest.fixture
def goals(monkeypatch):
    plan = GoalPlan()
    plan.install(monkeypatch)
    return plan


MINIMUM = {  # ends of each kind the vector runs must have produced (so no check is vacuous)
    "localization": {"success": 5, "left": 5, "horizon": 3},
    "navigation": {"success": 3, "left": 5, "horizon": 2},
    "drawer": {"success": 3, "left": 3, "horizon": 2, "failure": 3},
}


@pytest.mark.parametrize("task", ["localization", "navigation", "drawer"])
def test_success_is_the_reward_on_vector_env_episodes_and_evaluate_counts_them(task, goals):
    filt = PinnedFilter()
    n, episodes = 6, 42
    env = VectorTap(envs.make_vec(IDS[task], n, filter=filt, max_steps=MAX_STEPS[task], nthread=1))
    result = evaluate(Script(task, env, filt, seed=1), env, episodes=episodes, seed=100, progress=False)
    quota = [episodes // n + (i < episodes % n) for i in range(n)]
    counted = [ep for i in range(n) for ep in env.rec.episodes[i][: quota[i]]]
    ends, edge_calls = check_episodes(task, [ep for eps in env.rec.episodes for ep in eps])
    for kind, least in MINIMUM[task].items():
        assert ends[kind] >= least, ends
    if task != "drawer":  # leaving while the belief (or the goal) said "here": never a success
        assert edge_calls >= 2, ends
    check_evaluation(result, counted)


SINGLE_KINDS = {
    "localization": ("sim_error_at_start", "sim_error", "leave", "success", "sim_error", "horizon"),
    "navigation": ("sim_error_at_start", "sim_error", "leave", "success", "sim_error", "horizon"),
    "drawer": ("sim_error", "grasp_fail", "sim_error", "success", "sim_error", "leave"),
}


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # the blown-up state's norms
@pytest.mark.parametrize("task", ["localization", "navigation", "drawer"])
def test_sim_errors_are_never_a_success_and_the_single_env_evaluation_agrees(
    task, goals, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warnings to ./MUJOCO_LOG.TXT
    filt = PinnedFilter()
    kinds = SINGLE_KINDS[task]
    env = SingleTap(gym.make(IDS[task], filter=filt, max_steps=MAX_STEPS[task]), kinds, filt, goals)
    script = Script(task, env, filt, seed=2)
    result = evaluate(script, env, episodes=len(kinds), seed=500, progress=False)
    (episodes,) = env.rec.episodes
    ends, _ = check_episodes(task, episodes)
    assert ends["sim_error"] == kinds.count("sim_error") + kinds.count("sim_error_at_start"), ends
    check_evaluation(result, episodes)
