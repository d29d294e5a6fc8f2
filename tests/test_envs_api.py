"""The gymnasium API of the tabletop tasks: spaces, rewards, determinism, recording, rendering, bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs import Primitive, Scene
from tactile_bayes.actions import EAST, MOVE_DELTAS, NORTH, SOUTH, WEST

IDS = ["TactileLocalization-v0", "TactileNavigation-v0"]


@pytest.mark.parametrize("env_id", IDS)
def test_check_env(env_id):
    env = gym.make(
        env_id, scene="uncluttered", transition_noise=0.1, observation_noise=0.05, depth_noise=True
    )
    check_env(env.unwrapped, skip_render_check=True)
    # the noise options act: readings are noisy in free space, the depth image differs from the exact one
    clean = gym.make(env_id, scene="uncluttered", filter="uniform")
    obs_n, _ = env.reset(seed=3)
    obs_c, _ = clean.reset(seed=3)
    assert not np.array_equal(obs_n["depth"], obs_c["depth"])
    obs_n, *_ = env.step(EAST)
    assert obs_n["tactile"].std() > 0.03
    env = gym.make(env_id, scene="cluttered", render_mode="rgb_array")
    check_env(env.unwrapped)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8 and frame.std() > 0


@pytest.mark.parametrize("env_id", IDS)
def test_observation_and_info(env_id):
    env = gym.make(env_id, tau=8)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["tactile"].shape == (5, 8, 2) and not obs["tactile"].any()
    square = np.zeros((64, 64), bool)
    square[16:48, 16:48] = True  # the default start square, 16 px inside every edge
    np.testing.assert_allclose(obs["belief"][square], 1 / 32**2, rtol=1e-5)  # uniform over the square
    assert not obs["belief"][~square].any()
    assert set(info) >= {"pixel", "estimate", "is_success"}
    obs, reward, term, trunc, info = env.step(EAST)
    assert env.observation_space.contains(obs)
    assert obs["belief"].sum() == pytest.approx(1.0, abs=1e-4)
    assert reward in (0.0, 1.0) and isinstance(term, bool) and isinstance(trunc, bool)
    if env_id == "TactileNavigation-v0":
        assert obs["goal"].sum() == 1.0 and obs["goal"][tuple(info["goal"])] == 1.0


@pytest.mark.parametrize("env_id", IDS)
def test_reward_is_recomputed_from_info_with_the_default_filter(env_id):
    """With the default settings the filter is the shipped learned one (at tau = 8 it falls back to
    ``uniform``, whose MAP is never near the truth): the localisation reward is then recomputed on
    steps where the MAP does come within L1 <= 1."""
    from analysis.walks import on_table_actions
    from tactile_bayes import UniformObservation

    env = gym.make(env_id)
    assert not isinstance(env.unwrapped.filter.observation_model, UniformObservation)
    rewarded = 0
    for seed in (11, 1, 3, 5):
        _, info = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(32):
            a = int(rng.choice(on_table_actions(info["pixel"], 64)))
            _, reward, term, trunc, info = env.step(a)
            other = info["goal"] if env_id == "TactileNavigation-v0" else info["estimate"]
            eps = 3 if env_id == "TactileNavigation-v0" else 1
            assert reward == float(np.abs(info["pixel"] - other).sum() <= eps)
            assert info["is_success"] == bool(reward) and term == bool(reward)
            rewarded += reward
            if term or trunc:
                break
        if rewarded and env_id == "TactileLocalization-v0":
            break
    if env_id == "TactileLocalization-v0":
        assert rewarded >= 1, "the default filter localised in none of the episodes"


def _episode(env, seed, actions):
    out = []
    obs, info = env.reset(seed=seed)
    out.append((obs, info))
    for a in actions:
        obs, r, term, trunc, info = env.step(int(a))
        out.append((obs, r, term, trunc, info))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs, info))
    return out


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return a == b


@pytest.mark.parametrize("scene", ["uncluttered", "mesh"])
def test_same_seed_same_episode_bit_for_bit(scene):
    kwargs = dict(scene=scene, transition_noise=0.2, observation_noise=0.1, depth_noise=True, max_steps=6)
    actions = np.random.default_rng(0).integers(0, 4, 14)
    a = _episode(envs.TactileNavigationEnv(**kwargs), 7, actions)
    b = _episode(envs.TactileNavigationEnv(**kwargs), 7, actions)
    assert _same(a, b)
    c = _episode(envs.TactileNavigationEnv(**kwargs), 8, actions)
    assert not np.array_equal(a[0][0]["depth"], c[0][0]["depth"])


def test_scene_is_resampled_every_episode_from_the_seed():
    env = envs.TactileLocalizationEnv(scene="uncluttered")
    env.reset(seed=1)
    s1 = env.unwrapped.scene
    env.reset()
    assert env.unwrapped.scene != s1
    env.reset(seed=1)
    assert env.unwrapped.scene == s1


def test_leaving_the_scene_terminates_with_no_reward():
    env = envs.TactileLocalizationEnv(
        scene=Scene([Primitive("sphere", (0.03,), (0.25, 0.25))]), max_steps=100
    )
    _, info = env.reset(seed=0)
    for _ in range(30):
        _, reward, term, trunc, info = env.step(WEST)
        if term:
            break
    assert term and not trunc and reward == 0.0
    assert info["pixel"][1] < 0 and not info["is_success"]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(WEST)


def test_truncation_after_max_steps():
    env = envs.TactileNavigationEnv(scene="uncluttered", max_steps=3)
    for seed in range(5):
        env.reset(seed=seed)
        flags = []
        for a in (NORTH, SOUTH, NORTH):
            _, r, term, trunc, info = env.step(a)
            flags.append((term, trunc))
            if term:
                break
        if not any(t for t, _ in flags):
            assert flags[-1] == (False, True) and all(not tr for _, tr in flags[:-1])


def test_record_and_transition_noise_per_pixel_move():
    env = envs.TactileLocalizationEnv(scene="uncluttered", transition_noise=0.3, record=True, max_steps=200)
    obs, info = env.reset(seed=4)
    start = info["pixel"].copy()
    tactile = []
    for a in (NORTH, SOUTH, EAST, WEST) * 3:
        obs, _, term, trunc, info = env.step(a)
        tactile.append(obs["tactile"])
        if term or trunc:
            break
    rec = env.unwrapped.episode_record()
    t = len(rec["actions"])
    assert rec["depth"].dtype == np.float32 and rec["depth"].shape == (64, 64)
    assert rec["pixels"].dtype == np.int16 and rec["pixels"].shape == (t + 1, 2)
    assert rec["actions"].dtype == np.int8 and rec["moved"].dtype == np.int8
    assert rec["tactile"].dtype == np.float32 and rec["tactile"].shape == (t, 16, 2)
    np.testing.assert_array_equal(rec["pixels"][0], start)
    deltas = np.array(MOVE_DELTAS)[rec["moved"]]
    np.testing.assert_array_equal(np.diff(rec["pixels"].astype(int), axis=0), deltas)
    np.testing.assert_array_equal(rec["tactile"][: 5 * len(tactile)], np.concatenate(tactile)[:t])
    np.testing.assert_array_equal(rec["actions"][:5], [NORTH] * 5)
    frac = np.mean(rec["moved"] != rec["actions"])
    assert 0.1 < frac < 0.5  # 0.3 per pixel move, over ~60 moves


def test_transition_noise_zero_moves_as_commanded():
    env = envs.TactileLocalizationEnv(record=True)
    env.reset(seed=0)
    for a in (NORTH, EAST, SOUTH, WEST):
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    rec = env.unwrapped.episode_record()
    np.testing.assert_array_equal(rec["moved"], rec["actions"])


def test_observation_noise_is_gaussian_on_every_reading():
    kw = dict(scene=Scene([Primitive("sphere", (0.03,), (0.25, 0.25))]))
    clean, noisy = (
        envs.TactileLocalizationEnv(**kw),
        envs.TactileLocalizationEnv(observation_noise=0.05, **kw),
    )
    clean.reset(seed=0)
    noisy.reset(seed=0)
    o1, *_ = clean.step(EAST)
    o2, *_ = noisy.step(EAST)
    diff = (o2["tactile"] - o1["tactile"]).ravel()
    assert np.all(diff != 0)
    assert 0.035 < diff.std() < 0.065 and abs(diff.mean()) < 0.02


def test_render_rgb_array():
    env = gym.make("TactileNavigation-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(EAST)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (256, 256, 3)
    assert env.metadata["render_fps"] > 0
    # the gripper's green square is drawn where the gripper is
    r, c = env.unwrapped._core.rows[0].pixel
    assert tuple(frame[r * 4 + 1, c * 4 + 1]) == (40, 230, 60)


def test_record_video(tmp_path):
    pytest.importorskip("moviepy")
    env = gym.wrappers.RecordVideo(
        gym.make("TactileLocalization-v0", render_mode="rgb_array", max_steps=3),
        str(tmp_path),
        disable_logger=True,
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(EAST)
        done = term or trunc
    env.close()
    assert list(tmp_path.glob("*.mp4"))


@pytest.mark.parametrize("action", [4, -1, 1.5, "a", True, np.array([1, 2]), None])
def test_invalid_actions(action):
    env = envs.TactileLocalizationEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


def test_valid_action_types():
    env = envs.TactileLocalizationEnv(filter="uniform")
    _, info = env.reset(seed=0)
    pixel = info["pixel"].copy()
    for a in (np.int64(SOUTH), np.array(NORTH), EAST):  # numpy scalar, 0-d array, int
        _, _, term, trunc, info = env.step(a)
        pixel += 5 * np.array(MOVE_DELTAS[int(a)])
        np.testing.assert_array_equal(info["pixel"], pixel)  # each moved the way it names
        assert not term and not trunc


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(scene="kitchen"), "unknown preset"),
        (dict(scene=3), "preset name"),
        (dict(transition_noise=1.5), "transition_noise"),
        (dict(observation_noise=-0.1), "observation_noise"),
        (dict(observation_noise=float("nan")), "observation_noise"),
        (dict(tau=0), "tau"),
        (dict(image_size=4), "image_size"),
        (dict(max_steps=0), "max_steps"),
        (dict(render_mode="human"), "render_mode"),
        (dict(filter="nonexistent"), "unknown name"),
        (dict(filter=3.0), "filter"),
        (dict(depth_noise="lots"), "depth_noise"),
        (dict(depth_noise={"sigma": -1}), "sigma"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        envs.TactileLocalizationEnv(**kwargs)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Primitive("cone", (0.1,), (0, 0)), "type"),
        (lambda: Primitive("box", (0.1, 0.1), (0, 0)), "expected 3"),
        (lambda: Primitive("box", (0.1, -0.1, 0.02), (0, 0)), "half-sizes"),
        (lambda: Primitive("box", (0.1, 0.1, float("nan")), (0, 0)), "half-sizes"),
        (lambda: Primitive("sphere", (0.03,), (0.0, 0.0, 0.1)), r"\(x, y\)"),
        (lambda: Primitive("sphere", (0.03,), (float("inf"), 0.0)), "finite"),
        (lambda: Primitive("cylinder", (0.03, 0.2), (0, 0)), "height"),
        (lambda: Scene([Primitive("sphere", (0.03,), (0.44, 0.0))]), "off the table"),
        (lambda: Scene([Primitive("sphere", (0.03,), (0.0, -1.0))]), "off the table"),
        (lambda: Scene(["box"]), "Primitive or MeshObject"),
        (lambda: Scene([]), "1 to 64"),
        (lambda: envs.MeshObject(mesh="no_such_mesh.stl", position=(0, 0)), "no file"),
        (lambda: envs.MeshObject(mesh=42, position=(0, 0)), "MeshObject.mesh"),
        (lambda: envs.MeshObject(mesh="cog", position=(0, 0), scale=-1), "scale"),
        (lambda: envs.MeshObject(mesh="cog", position=(0, 0), scale=3), "exceeds"),
    ],
)
def test_bad_scenes(make, match):
    with pytest.raises((ValueError, TypeError, FileNotFoundError), match=match):
        make()


def test_bad_projection_inputs():
    env = envs.TactileLocalizationEnv()
    u = env.unwrapped
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        u.world_to_pixel(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="finite"):
        u.world_to_pixel([[0.0, np.nan, 0.0]])
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        u.pixel_to_world(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="below the camera"):
        u.pixel_to_world([[1, 2]], height=5.0)
    with pytest.raises(ValueError, match="behind the camera"):
        u.world_to_pixel([[0.0, 0.0, 3.0]])


def test_step_before_reset():
    with pytest.raises(RuntimeError, match="reset"):
        envs.TactileLocalizationEnv().step(0)


def test_unstable_physics_ends_the_episode_with_sim_error(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warning to ./MUJOCO_LOG.TXT
    env = envs.TactileLocalizationEnv(scene="uncluttered")
    obs0, _ = env.reset(seed=0)
    m = env.unwrapped.model
    for i in range(2):  # an energy-injecting joint: the fingers blow up within an action
        m.dof_damping[m.joint(f"finger{i}_hinge").dofadr[0]] = -50.0
    obs, reward, term, trunc, info = env.step(EAST)
    assert trunc and not term and reward == 0.0
    assert "sim_error" in info and "MuJoCo" in info["sim_error"]
    for v in obs.values():
        assert np.isfinite(v).all()
    np.testing.assert_array_equal(obs["belief"], obs0["belief"])  # the last valid belief
    with pytest.raises(RuntimeError):
        env.step(EAST)
    # the model is the environment's, re-placed every episode (edits to it persist): undo the edit
    from envs.sim import FINGER_DAMPING

    for i in range(2):
        m.dof_damping[m.joint(f"finger{i}_hinge").dofadr[0]] = FINGER_DAMPING
    env.reset(seed=1)
    assert env.unwrapped.model is m
    obs, reward, term, trunc, info = env.step(EAST)
    assert "sim_error" not in info and np.isfinite(obs["tactile"]).all()


def test_degenerate_filter_update_truncates_with_filter_error():
    import torch

    from tactile_bayes import HistogramFilter, ShiftTransition

    def impossible(observation, action, image):
        return torch.full(image.shape, -torch.inf)

    env = envs.TactileLocalizationEnv(filter=HistogramFilter(ShiftTransition(0.0), impossible))
    env.reset(seed=0)
    obs, reward, term, trunc, info = env.step(EAST)
    assert trunc and reward == 0.0 and "degenerate" in info["filter_error"]
    assert np.isfinite(obs["belief"]).all() and obs["belief"].sum() == pytest.approx(1.0, abs=1e-4)
    env.reset(seed=1)  # a reset restarts the filter
    assert env.unwrapped.filter.belief.shape == (1, 64, 64)


def test_the_exit_belief_boundary_conditions_the_belief_on_the_hand_being_on_the_image():
    # uniform tactile model: only the motion shapes the belief. Two NORTH actions (10 pixel moves) from a
    # uniform prior: "exit" leaves the bottom 10 rows empty and the rest uniform; the default "stay" piles
    # the 11 rows' probability of the top edge onto row 0
    rows = {}
    for boundary in ("exit", None):
        env = envs.make_vec(
            "TactileLocalization-v0", 2, filter="uniform", belief_boundary=boundary, start_margin=0
        )  # the whole-image variant: the prior reaches the edges
        obs, info = env.reset(seed=11)
        start_rows = info["pixel"][:, 0]
        for _ in range(2):
            obs, _, term, _, _ = env.step(np.full(2, NORTH))
        env.close()
        live = ~term & (start_rows >= 10)
        rows[boundary] = obs["belief"][live].sum(axis=2)  # (n, H) probability per row
        np.testing.assert_allclose(obs["belief"].sum(axis=(1, 2)), 1.0, atol=1e-5)
    assert len(rows["exit"]) > 0
    np.testing.assert_allclose(rows["exit"][:, 54:], 0.0)
    np.testing.assert_allclose(rows["exit"][:, :54], 1 / 54, rtol=1e-4)
    np.testing.assert_allclose(rows[None][:, 0], 11 / 64, rtol=1e-4)


def test_a_belief_boundary_the_filter_cannot_take_is_refused():
    with pytest.raises(ValueError, match="belief_boundary: expected None or one of"):
        envs.make_vec("TactileLocalization-v0", 1, filter="uniform", belief_boundary="wrap")
    from tactile_bayes import ParticleFilter, UniformObservation

    particle = ParticleFilter(UniformObservation())
    with pytest.raises(ValueError, match="has no KernelTransition"):
        envs.make_vec("TactileLocalization-v0", 1, filter=particle, belief_boundary="exit")


def test_the_stay_rule_piles_the_belief_on_the_border_and_the_exit_rule_does_not():
    from analysis.belief_boundary import border_share

    stay, n_stay = border_share("stay", steps=30, seed=5, num_envs=4)
    leave, n_exit = border_share("exit", steps=30, seed=5, num_envs=4)
    assert n_stay > 50 and n_exit > 50
    assert stay > 0.2 > 0.05 > leave
