"""DrawerOpening-v0: grasp physics, handles, the window prior, determinism, vector env, walks, bad input."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import envs
from envs.core import make_core
from envs.sim import drawer as ds
from envs.tasks import drawer
from tactile_bayes import HistogramFilter, ShiftTransition, UniformObservation
from tactile_bayes.actions import EAST, MOVE_DELTAS, NORTH, SOUTH, WEST

GRASP = drawer.GRASP


def _run(env, actions):
    """Step ``actions`` until the episode ends; returns the last step's (obs, reward, term, trunc, info)."""
    out = None
    for a in actions:
        out = env.step(a)
        if out[2] or out[3]:
            break
    return out


# -- grasping -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ds.HANDLE_KINDS)
def test_scripted_policy_that_knows_the_displacement_opens_every_handle_type(kind):
    env = gym.make("DrawerOpening-v0", handles=kind)
    u = env.unwrapped
    for seed in range(8):
        env.reset(seed=seed)
        plan = u.oracle_actions()
        assert plan[-1] == GRASP and len(plan) <= drawer.MAX_STEPS
        obs, reward, term, trunc, info = _run(env, plan)
        assert info["grasped"] and term and not trunc, (seed, info)
        assert reward == 1.0 and info["is_success"], (kind, seed, info["drawer_opening"])
        assert info["drawer_opening"] >= drawer.OPEN_THRESHOLD
        assert info["handle_kind"] == kind
        assert not obs["tactile"].any()  # GRASP has no tactile reading


def _offset_plan(u, rows: int, cols: int) -> list[int]:
    """The scripted plan's moves, then ``rows``/``cols`` extra moves (signed), then GRASP."""
    moves = u.oracle_actions()[:-1]
    moves += [SOUTH if rows > 0 else NORTH] * abs(rows) + [EAST if cols > 0 else WEST] * abs(cols)
    return moves + [GRASP]


@pytest.mark.parametrize("kind", ds.HANDLE_KINDS)
def test_a_grasp_away_from_the_handle_does_not_open_the_drawer(kind):
    env = gym.make("DrawerOpening-v0", handles=kind)
    u = env.unwrapped
    # two moves (9 cm) above or below where a grasp holds, straight or diagonally away: a bar or strap
    # can be up to 24 cm long, so sideways offsets alone may still straddle it
    grasps = 0
    for seed, (rows, cols) in enumerate([(2, 0), (-2, 0), (2, 2), (-2, -2), (2, -2), (-2, 2)]):
        env.reset(seed=seed)
        obs, reward, term, trunc, info = _run(env, _offset_plan(u, rows, cols))
        if not info["grasped"]:  # the detour left the image first: an ended episode without reward
            assert term and reward == 0.0
            continue
        grasps += 1
        away = abs(info["pixel"][0] - info["handle_pixel"][0]) * u._core.pitch
        assert away > 0.065, away  # at least 6.5 cm above or below where a grasp holds
        assert reward == 0.0 and term and not info["is_success"], (kind, seed, rows, cols)
        assert abs(info["drawer_opening"]) < 0.01  # it did not move (a slipping grasp drags mm at most)
    assert grasps >= 5


def test_random_policy_rarely_succeeds():
    """Uniform random actions (GRASP included): measured 7 of 200 episodes (3.5%); GRASP at the start 6 of 200."""
    env = gym.make("DrawerOpening-v0")
    rng = np.random.default_rng(0)
    wins, n = 0, 60
    for ep in range(n):
        env.reset(seed=500 + ep)
        obs, reward, term, trunc, info = _run(env, rng.integers(0, 5, size=drawer.MAX_STEPS).tolist())
        wins += reward
    print(f"random policy opened {wins:.0f} of {n} drawers")
    assert wins / n < 0.2


def test_the_drawer_moves_only_when_grasped_and_pulled(monkeypatch):
    env = gym.make("DrawerOpening-v0")
    rng = np.random.default_rng(1)
    touches, steps = 0, 0
    for ep in range(12):  # moves only: the fingers brush the handle, the drawer must stay shut
        env.reset(seed=700 + ep)
        for a in rng.integers(0, 4, size=drawer.MAX_STEPS):
            obs, reward, term, trunc, info = env.step(int(a))
            steps += 1
            touches += np.abs(obs["tactile"]).max() > 0.5
            assert abs(info["drawer_opening"]) < 1e-3 and reward == 0.0
            if term or trunc:
                break
    assert touches >= 10, "the walks must actually brush handles for this test to mean anything"

    # a grasp that closes on the handle but does not pull leaves it shut; the same grasp pulling opens it
    u = env.unwrapped
    no_pull = tuple(
        p if p[0] not in ("pull", "hold") else (p[0], ds.GRASP_REACH, p[2], p[3]) for p in drawer.GRASP_PHASES
    )
    for phases, opened in ((no_pull, False), (drawer.GRASP_PHASES, True)):
        monkeypatch.setattr(drawer, "GRASP_PHASES", phases)
        u.task.grasp_plan = drawer.grasp_controls_template()
        env.reset(seed=3)
        obs, reward, term, trunc, info = _run(env, u.oracle_actions())
        assert info["grasped"] and (info["drawer_opening"] >= drawer.OPEN_THRESHOLD) == opened
        if not opened:
            assert abs(info["drawer_opening"]) < 2e-3


def test_grip_servos_exist_only_while_gripping():
    env = gym.make("DrawerOpening-v0")
    env.reset(seed=0)
    u = env.unwrapped
    m = u.model
    lay = u._core.rows[0].layout
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_ACTUATION
    assert (m.dof_armature[list(lay.base.finger_dof)] == 0).all()
    _run(env, [EAST, GRASP])
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_ACTUATION  # switched off again
    assert (m.dof_armature[list(lay.base.finger_dof)] == 0).all()


# -- prior, image, projection -------------------------------------------------------------------------


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), center=st.sampled_from(drawer.PRIOR_CENTERS))
def test_the_prior_window_always_contains_the_true_state(seed, center):
    window = 11 if center == "gripper" else 37
    env = envs.DrawerOpeningEnv(prior_center=center, prior_window=window)
    obs, info = env.reset(seed=seed)
    b = obs["belief"]
    r, c = info["pixel"]
    assert b[r, c] > 0
    # the support is the window around the gripper (or the handle's pixel), clipped to the image
    centre = info["pixel"] if center == "gripper" else np.rint(info["handle_pixel"]).astype(int)
    lo, hi = np.maximum(centre - window // 2, 0), np.minimum(centre + window // 2, 63)
    expected = np.zeros((64, 64), bool)
    expected[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1] = True
    np.testing.assert_array_equal(b > 0, expected)
    np.testing.assert_allclose(b[expected], 1.0 / expected.sum(), rtol=1e-5)
    if center == "gripper":
        assert expected.sum() == window * window  # never clipped at these settings
    # the displacement is within its range and moved the handle by exactly that in the image
    d = info["displacement"]
    assert (np.abs(d) <= drawer.MAX_DISPLACEMENT).all()
    pitch = env._core.pitch
    np.testing.assert_allclose(info["handle_pixel"] - info["pixel"], [-d[1] / pitch, d[0] / pitch], atol=1e-9)


def test_a_handle_centred_prior_must_contain_the_gripper():
    with pytest.raises(ValueError, match="prior_window >= 37"):
        envs.DrawerOpeningEnv(prior_center="handle")


def test_depth_image_shows_the_handle_where_the_projection_puts_it():
    env = gym.make("DrawerOpening-v0", handles="knob")
    u = env.unwrapped
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        depth = obs["depth"]
        m = u.model
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        head = d.geom_xpos[m.geom("handle_head").id]
        row, col = u.world_to_pixel(head[None])[0]
        face = ds.normalise_depth(ds.CAMERA_DISTANCE)  # the closed drawer face
        knob = np.argwhere(depth > face + 0.05)
        assert len(knob) > 4
        np.testing.assert_allclose(knob.mean(axis=0), [row, col], atol=0.75)
        # the carcass, the face and the handle are the levels of the normalised image
        assert depth.min() == pytest.approx(
            float(ds.normalise_depth(ds.CAMERA_DISTANCE + ds.DRAWER_PROUD)), abs=0.01
        )
        assert depth.max() <= float(ds.normalise_depth(ds.CAMERA_DISTANCE - 0.06))
        # the hand's pixel is the projection of the hand's base
        state = u.sim_state()
        hand = state[1 + u._core.rows[0].layout.base.hand_qpos : 4 + u._core.rows[0].layout.base.hand_qpos]
        np.testing.assert_allclose(u.world_to_pixel(hand[None])[0], info["pixel"], atol=1e-6)
        np.testing.assert_allclose(u.pixel_to_world(info["pixel"][None])[0], hand, atol=1e-9)


def test_every_handle_kind_is_sampled_with_random_sizes():
    env = gym.make("DrawerOpening-v0")
    kinds, sizes = set(), set()
    for seed in range(24):
        env.reset(seed=seed)
        h = env.unwrapped.handle
        kinds.add(h.kind)
        sizes.add(h.sizes)
        assert h["clearance"] <= ds.TIP_DISTANCE - ds.sim.TIP_RADIUS  # sensing tips never enter the gap
    assert kinds == set(ds.HANDLE_KINDS) and len(sizes) == 24
    # every kind builds a model of the same size, so one rollout steps any mix of them
    rng = np.random.default_rng(0)
    models = [
        ds.compile_drawer(ds.sample_handle(rng, k), ds.FrontCamera(64), (0, 0.8)) for k in ds.HANDLE_KINDS
    ]
    sigs = {ds.sim.size_signature(m) for m in models}
    assert len(sigs) == 1


# -- gymnasium API ------------------------------------------------------------------------------------


def test_check_env():
    noisy = gym.make("DrawerOpening-v0", transition_noise=0.1, observation_noise=0.05, depth_noise=True)
    check_env(noisy.unwrapped, skip_render_check=True)
    # the noise options act: noisy readings in free space, a depth image unlike the exact one
    clean = gym.make("DrawerOpening-v0", filter="uniform")
    obs_n, _ = noisy.reset(seed=3)
    obs_c, _ = clean.reset(seed=3)
    assert not np.array_equal(obs_n["depth"], obs_c["depth"])
    obs_n, *_ = noisy.step(NORTH)
    assert obs_n["tactile"].std() > 0.03
    rendered = gym.make("DrawerOpening-v0", render_mode="rgb_array")
    check_env(rendered.unwrapped)
    rendered.reset(seed=0)
    frame = rendered.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8 and frame.std() > 0


def test_observation_spaces_and_info():
    env = gym.make("DrawerOpening-v0", tau=8, filter="uniform")  # a learned default may need tau = 16
    assert env.action_space == gym.spaces.Discrete(5)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert set(obs) == {"depth", "belief", "tactile"} and obs["tactile"].shape == (5, 8, 2)
    assert set(info) >= {"pixel", "estimate", "is_success", "handle_pixel", "handle_kind", "displacement"}
    obs, reward, term, trunc, info = env.step(NORTH)
    assert env.observation_space.contains(obs) and obs["belief"].sum() == pytest.approx(1.0, abs=1e-4)


def _episode(env, seed, actions):
    out = [env.reset(seed=seed)]
    for a in actions:
        step = env.step(int(a))
        out.append(step)
        if step[2] or step[3]:
            out.append(env.reset())
    return out


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return a == b


def test_same_seed_same_episode_bit_for_bit():
    kwargs = dict(transition_noise=0.1, observation_noise=0.05, depth_noise=True)
    actions = np.random.default_rng(3).integers(0, 5, size=14)
    a = _episode(gym.make("DrawerOpening-v0", **kwargs), 11, actions)
    b = _episode(gym.make("DrawerOpening-v0", **kwargs), 11, actions)
    assert _same(a, b)
    c = _episode(gym.make("DrawerOpening-v0", **kwargs), 12, actions)
    assert not _same(a[0][0]["depth"], c[0][0]["depth"])


def test_noise_options_act_per_pixel_move():
    env = gym.make("DrawerOpening-v0", transition_noise=0.3, observation_noise=0.1, record=True)
    env.reset(seed=0)
    for a in (EAST, EAST, NORTH, WEST):
        env.step(a)
    rec = env.unwrapped.episode_record()
    assert (rec["moved"] != rec["actions"]).any()
    deltas = np.diff(rec["pixels"].astype(int), axis=0)
    np.testing.assert_array_equal(deltas, np.array(MOVE_DELTAS)[rec["moved"]])
    assert rec["tactile"].std() > 0.05  # Gaussian noise on every reading, contact or not


def test_leaving_the_workspace_terminates_without_reward():
    env = gym.make("DrawerOpening-v0")
    obs, info = env.reset(seed=0)
    for _ in range(drawer.MAX_STEPS):
        obs, reward, term, trunc, info = env.step(WEST)
        if term or trunc:
            break
    assert term and not trunc and reward == 0.0 and info["pixel"][1] < 0


def test_truncation_after_max_steps():
    env = gym.make("DrawerOpening-v0", max_steps=3)
    env.reset(seed=0)
    outs = [env.step(a) for a in (EAST, WEST, EAST)]
    assert [o[3] for o in outs] == [False, False, True] and not any(o[2] for o in outs)


def test_render_and_record():
    env = gym.make("DrawerOpening-v0", render_mode="rgb_array", record=True)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
    env.step(EAST)
    rec = env.unwrapped.episode_record()
    assert (
        rec["pixels"].shape == (6, 2)
        and rec["tactile"].shape == (5, 16, 2)
        and rec["depth"].shape == (64, 64)
    )
    env.step(GRASP)
    assert len(env.unwrapped.episode_record()["actions"]) == 5  # GRASP is not a pixel move


def test_unstable_physics_ends_the_episode_with_sim_error(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warning to ./MUJOCO_LOG.TXT
    env = envs.DrawerOpeningEnv()
    obs0, _ = env.reset(seed=0)
    m = env.model
    for i in range(2):
        m.dof_damping[m.joint(f"finger{i}_hinge").dofadr[0]] = -50.0
    obs, reward, term, trunc, info = env.step(EAST)
    assert trunc and not term and reward == 0.0 and "MuJoCo" in info["sim_error"]
    assert all(np.isfinite(v).all() for v in obs.values())
    np.testing.assert_array_equal(obs["belief"], obs0["belief"])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(EAST)


# -- filters ------------------------------------------------------------------------------------------


def test_the_default_filter_is_the_registered_drawer_filter_when_it_fits(monkeypatch):
    import envs.core.filters as filters

    made = []

    def fits(*, batch_size, transition_noise, env_info):
        assert env_info["task"] == "drawer" and env_info["prior_window"] == 11
        made.append(batch_size)
        return HistogramFilter(ShiftTransition(transition_noise), UniformObservation())

    def does_not_fit(*, batch_size, transition_noise, env_info):
        raise filters.IncompatibleFilterError("trained for tau=16")

    monkeypatch.setitem(filters._REGISTRY, "drawer", fits)
    assert drawer.default_filter_name() == "drawer"
    envs.make_vec("DrawerOpening-v0", 2).close()
    assert made == [2]
    monkeypatch.setitem(filters._REGISTRY, "drawer", does_not_fit)
    with pytest.warns(UserWarning, match="skipped"):
        env = envs.DrawerOpeningEnv(tau=8)
    assert isinstance(env.filter.observation_model, UniformObservation)  # fell back to "uniform"


def test_default_filter_and_the_prior_it_is_reset_with():
    expected = "drawer" if "drawer" in envs.available_filters() else "uniform"
    assert drawer.default_filter_name() == expected

    seen = {}

    class Recording(UniformObservation):
        def forward(self, observation, action, image):
            seen.setdefault("obs", []).append(tuple(observation.shape))
            return super().forward(observation, action, image)

    filt = HistogramFilter(ShiftTransition(0.0), Recording())
    env = gym.make("DrawerOpening-v0", filter=filt)
    obs, info = env.reset(seed=5)
    np.testing.assert_allclose(
        filt.belief[0].numpy(), env.unwrapped.prior / env.unwrapped.prior.sum(), rtol=1e-5
    )
    env.step(EAST)
    assert seen["obs"] == [(1, 16, 2)] * 5  # one update per pixel move, reading (B, tau, 2)
    # with an exact motion model and no information, the window moved with the hand: truth at its centre
    b = env.unwrapped.filter.belief[0].numpy()
    support = np.argwhere(b > 0)
    np.testing.assert_array_equal(support.min(axis=0) + 5, env.unwrapped._core.rows[0].pixel)
    env.step(GRASP)  # no update on GRASP
    assert len(seen["obs"]) == 5


# -- vector env ---------------------------------------------------------------------------------------


def test_vector_env_agrees_exactly_with_separate_envs():
    n = 3
    # the uniform filter: this checks the simulator's batching (a learned filter's own batched float
    # arithmetic may differ in the last bits between batch sizes)
    kwargs = dict(transition_noise=0.1, observation_noise=0.05, max_steps=5, filter="uniform")
    vec = envs.make_vec("DrawerOpening-v0", n, **kwargs)
    singles = [envs.DrawerOpeningEnv(**kwargs) for _ in range(n)]
    obs, infos = vec.reset(seed=40)
    for i, e in enumerate(singles):
        s_obs, s_info = e.reset(seed=40 + i)
        for k in obs:
            np.testing.assert_array_equal(obs[k][i], s_obs[k])
    rng = np.random.default_rng(0)
    pending = [False] * n
    resets = 0
    for _ in range(12):
        actions = rng.choice(5, size=n, p=[0.22, 0.22, 0.22, 0.22, 0.12])
        obs, rew, term, trunc, infos = vec.step(actions)
        for i, e in enumerate(singles):
            if pending[i]:
                s_obs, s_info = e.reset()
                s_rew, s_term, s_trunc = 0.0, False, False
                pending[i] = False
                resets += 1
            else:
                s_obs, s_rew, s_term, s_trunc, s_info = e.step(int(actions[i]))
                pending[i] = s_term or s_trunc
            for k in obs:
                np.testing.assert_array_equal(obs[k][i], s_obs[k], err_msg=f"env {i} key {k}")
            assert (rew[i], term[i], trunc[i]) == (s_rew, s_term, s_trunc)
            np.testing.assert_array_equal(infos["pixel"][i], s_info["pixel"])
            assert infos["drawer_opening"][i] == s_info["drawer_opening"]
    assert resets >= n
    vec.close()


def test_gym_make_vec_and_disabled_autoreset():
    vec = gym.make_vec(
        "DrawerOpening-v0", num_envs=2, vectorization_mode="vector_entry_point", tau=4, filter="uniform"
    )
    assert vec.action_space == gym.spaces.MultiDiscrete([5, 5])
    obs, _ = vec.reset(seed=0)
    assert vec.observation_space.contains(obs) and obs["tactile"].shape == (2, 5, 4, 2)
    vec.close()
    vec = envs.make_vec("DrawerOpening-v0", 2, autoreset_mode="disabled")
    vec.reset(seed=0)
    vec.step(np.array([GRASP, EAST]))  # row 0 ends by a (failed or not) GRASP
    obs, rew, term, trunc, infos = vec.step(np.array([EAST, EAST]))
    assert term[0] and not trunc[0] and rew[0] == 0.0  # a finished GRASP stays terminated
    with pytest.raises(ValueError, match="0..4"):
        vec.step(np.array([5, 0]))
    vec.close()


# -- walks for filter training ------------------------------------------------------------------------


def test_generate_drawer_walks(tmp_path):
    recs = list(drawer.generate_drawer_walks(episodes=3, seed=7, actions=4, num_envs=2, tau=8))  # "uniform"
    again = list(drawer.generate_drawer_walks(episodes=3, seed=7, actions=4, num_envs=3, tau=8))
    assert len(recs) == 3 and _same(recs, again)  # batching does not change a walk
    core = make_core("drawer", num_envs=1, tau=8, filter="uniform")
    for i, rec in enumerate(recs):
        assert rec["pixels"].shape == (21, 2) and rec["pixels"].dtype == np.int16
        assert rec["actions"].shape == rec["moved"].shape == (20,) and rec["tactile"].shape == (20, 8, 2)
        assert rec["depth"].shape == (64, 64) and rec["depth"].dtype == np.float32
        np.testing.assert_array_equal(
            np.diff(rec["pixels"].astype(int), axis=0), np.array(MOVE_DELTAS)[rec["moved"]]
        )
        # walk i is the episode of environment seed 7 + i, confined to the region around its handle
        env = envs.DrawerOpeningEnv(tau=8, filter="uniform")
        obs, info = env.reset(seed=int(rec["seeds"]))
        assert int(rec["seeds"]) == 7 + i
        np.testing.assert_array_equal(rec["depth"], obs["depth"])
        np.testing.assert_array_equal(rec["pixels"][0], info["pixel"])
        region = drawer.walk_region(info["handle_pixel"], 64, core.pitch, drawer.MAX_DISPLACEMENT)
        assert ((rec["pixels"] >= region[:, 0]) & (rec["pixels"] <= region[:, 1])).all()
    # the walk dataset format (analysis.dataset) takes them as they are: a shard round-trips
    from analysis import dataset

    stacked = {k: np.stack([r[k] for r in recs]) for k in dataset.FIELDS}
    path = dataset.write_shard(tmp_path, 0, stacked)
    back = dataset.read_shard(path, image_size=64, tau=8)
    assert _same({k: back[k] for k in stacked}, stacked)


# -- bad input ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("action", [5, -1, 1.5, "a", True, np.array([1, 2]), None])
def test_invalid_actions(action):
    env = envs.DrawerOpeningEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(handles="doorknob"), "handle kind"),
        (dict(handles=[]), "at least one"),
        (dict(handles=3), "handles"),
        (dict(prior_window=10), "odd"),
        (dict(prior_window=0), "prior_window"),
        (dict(prior_center="robot"), "prior_center"),
        (dict(max_displacement=-0.1), "max_displacement"),
        (dict(max_displacement=float("nan")), "max_displacement"),
        (dict(transition_noise=1.5), "transition_noise"),
        (dict(observation_noise=-1.0), "observation_noise"),
        (dict(image_size=16), "image_size"),
        (dict(tau=0), "tau"),
        (dict(max_steps=0), "max_steps"),
        (dict(render_mode="human"), "render_mode"),
        (dict(filter="nonexistent"), "unknown name"),
        (dict(depth_noise="lots"), "depth_noise"),
        (dict(record=1), "record"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        envs.DrawerOpeningEnv(**kwargs)


def test_bad_handles_and_calls():
    with pytest.raises(ValueError, match="sizes"):
        ds.Handle("bar", (("span", 0.2),))
    with pytest.raises(ValueError, match="finite"):
        ds.Handle("knob", (("head", 0.04), ("thickness", float("nan")), ("stem", 0.01), ("clearance", 0.035)))
    with pytest.raises(RuntimeError, match="reset"):
        envs.DrawerOpeningEnv().step(0)
    env = envs.DrawerOpeningEnv()
    with pytest.raises(ValueError, match="options"):
        env.reset(seed=0, options={"handle": "bar"})
    core = make_core("drawer", num_envs=1, walk=True)  # walks have no GRASP
    core.reset([0], [np.random.default_rng(0)])
    with pytest.raises(ValueError, match="GRASP"):
        core.step(np.array([GRASP]), active=[0])
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        env.unwrapped.pixel_to_world(np.zeros((2, 3)))


def test_a_fixed_handle_is_kept_every_episode():
    h = ds.sample_handle(np.random.default_rng(4), "cup")
    env = envs.DrawerOpeningEnv(handles=h)
    for seed in range(2):
        obs, info = env.reset(seed=seed)
        assert env.handle == h
        assert all(np.isfinite(v).all() for v in obs.values())
    assert torch.isfinite(env.filter.log_belief.exp()).all()
