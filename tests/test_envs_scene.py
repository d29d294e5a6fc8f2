"""Scenes and presets, user meshes, depth noise and the filter registry of the tabletop environments."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

import envs
from envs import DepthNoise, MeshObject, Primitive, Scene, sample_scene, sim
from envs.core.filters import reset_rows
from envs.depth_noise import preprocess
from envs.scene import MAX_OBJECT_HEIGHT, MIN_OBJECT_HEIGHT, VIEW_SIZE
from tactile_bayes import HistogramFilter, ShiftTransition, UniformObservation


@pytest.mark.parametrize("preset, n", [("uncluttered", 4), ("cluttered", 10), ("mesh", 5)])
def test_presets(preset, n):
    for seed in range(5):
        scene = sample_scene(preset, np.random.default_rng(seed))
        assert len(scene.objects) == n
        assert scene == sample_scene(preset, np.random.default_rng(seed))  # deterministic
        for i, a in enumerate(scene.objects):
            x, y = a.position
            r = a.footprint_radius
            assert abs(x) + r <= VIEW_SIZE / 2 and abs(y) + r <= VIEW_SIZE / 2  # inside the camera's view
            # tall enough that the fingertips (bottom at 9 mm) always hit it, low enough to pass over
            assert MIN_OBJECT_HEIGHT - 1e-9 <= a.height <= MAX_OBJECT_HEIGHT
            for b in scene.objects[i + 1 :]:
                assert math.dist(a.position, b.position) >= r + b.footprint_radius  # no overlap
    if preset != "mesh":
        kinds = {o.type for s in range(10) for o in sample_scene(preset, np.random.default_rng(s)).objects}
        assert kinds == set(envs.PRIMITIVE_TYPES)


def test_mesh_preset_draws_distinct_shipped_meshes():
    names = set()
    for seed in range(10):
        scene = sample_scene("mesh", np.random.default_rng(seed))
        these = [o.asset.name for o in scene.objects]
        assert len(set(these)) == 5
        names |= set(these)
    assert len(names) > 12  # all 20 are in the pool


def test_user_scene_with_trimesh_and_file(tmp_path):
    box = trimesh.creation.box(extents=(0.06, 0.04, 0.05))
    path = tmp_path / "thing.stl"
    trimesh.creation.cylinder(radius=0.03, height=0.06).export(path)
    scene = Scene(
        [
            MeshObject(mesh=box, position=(0.1, 0.1), yaw=0.3),
            MeshObject(mesh=str(path), position=(-0.1, 0.0), scale=1.2),
            MeshObject(mesh="star5", position=(0.1, -0.15)),
            Primitive("capsule", (0.02, 0.04), (-0.15, -0.15), yaw=1.0),
        ]
    )
    env = envs.TactileNavigationEnv(scene=scene)
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    for o, h in zip(scene.objects[:2], (0.05, 0.072), strict=True):
        r, c = np.rint(u.world_to_pixel([[*o.position, 0.0]])[0]).astype(int)
        assert obs["depth"][r, c] == pytest.approx(h / sim.DEPTH_MAX_HEIGHT, abs=1e-3)
    # the scene is fixed: same objects every episode, only start and goal change
    obs2, info2 = env.reset()
    np.testing.assert_array_equal(obs["depth"], obs2["depth"])
    assert u.scene is scene


def test_capsule_lies_on_the_table_along_its_yaw():
    cap = Primitive("capsule", (0.02, 0.05), (0.0, 0.0), yaw=0.0)
    env = envs.TactileLocalizationEnv(scene=Scene([cap]))
    obs, _ = env.reset(seed=0)
    d = obs["depth"]
    rows, cols = np.nonzero(d > 0.01)
    assert np.ptp(cols) > 2 * np.ptp(rows)  # long along x (EAST) at yaw 0
    assert d.max() * sim.DEPTH_MAX_HEIGHT == pytest.approx(0.04, abs=1e-3)


def test_depth_noise_corrupts_and_preprocessing_repairs():
    env = envs.TactileLocalizationEnv(scene="cluttered")
    obs, _ = env.reset(seed=0)
    exact = env.unwrapped.depth_metric
    params = DepthNoise()
    raw = params.corrupt(exact, np.random.default_rng(0))
    missing = np.isnan(raw)
    assert 0.005 < missing.mean() < 0.2
    finite = ~missing
    err = np.abs(raw[finite] - exact[finite])
    assert (err > 0.05).sum() > 0  # outliers
    clean = preprocess(raw, params, fill_depth=sim.CAMERA_HEIGHT)
    assert np.isfinite(clean).all()
    assert np.median(np.abs(clean - exact)) < 0.005
    assert (np.abs(clean - exact) > 0.05).mean() < 0.01  # outliers rejected, holes filled
    noisy_env = envs.TactileLocalizationEnv(scene="cluttered", depth_noise=True)
    noisy, _ = noisy_env.reset(seed=0)
    assert not np.array_equal(noisy["depth"], obs["depth"])
    assert noisy["depth"].min() >= 0 and noisy["depth"].max() <= 1
    assert np.abs(noisy["depth"] - obs["depth"]).mean() < 0.05
    # a scale factor: 0 is exact, 2 is twice the noise
    assert DepthNoise().scaled(2).sigma == pytest.approx(2 * DepthNoise().sigma)
    zero, _ = envs.TactileLocalizationEnv(scene="cluttered", depth_noise=0).reset(seed=0)
    np.testing.assert_array_equal(zero["depth"], obs["depth"])


def test_depth_normalisation_is_a_fixed_metric_map():
    assert sim.normalise_depth(sim.CAMERA_HEIGHT) == 0.0
    assert sim.normalise_depth(sim.CAMERA_HEIGHT - sim.DEPTH_MAX_HEIGHT / 2) == pytest.approx(0.5)
    assert sim.normalise_depth(0.0) == 1.0  # clipped
    assert sim.height_to_normalised(0.03) == pytest.approx(0.2)


def test_filter_registry():
    assert "uniform" in envs.available_filters()
    assert envs.default_filter_name() in envs.available_filters()
    seen = {}

    def factory(*, batch_size, transition_noise, env_info):
        seen.update(batch_size=batch_size, transition_noise=transition_noise, tau=env_info["tau"])
        return HistogramFilter(ShiftTransition(transition_noise), UniformObservation())

    envs.register_filter("test-probe", factory, overwrite=True)
    with pytest.raises(ValueError, match="already registered"):
        envs.register_filter("test-probe", factory)
    env = envs.TactileLocalizationEnv(filter="test-probe", transition_noise=0.1, tau=8)
    assert seen == {"batch_size": 1, "transition_noise": 0.1, "tau": 8}
    assert env.unwrapped.filter.transition.noise == 0.1
    env.reset(seed=0)
    assert env.unwrapped.filter.batch_size == 1
    with pytest.raises(ValueError, match="unknown name"):
        envs.make_filter("nope", batch_size=1, transition_noise=0.0, env_info={})
    envs.register_filter("test-bad", lambda **kw: "not a filter", overwrite=True)
    with pytest.raises(TypeError, match="expected a tactile_bayes.Filter"):
        envs.TactileLocalizationEnv(filter="test-bad")


def test_env_steps_the_filter_after_every_pixel_move_with_the_commanded_direction():
    calls = []

    class Spy(UniformObservation):
        def forward(self, observation, action, image):
            calls.append((observation.clone(), action.clone()))
            return super().forward(observation, action, image)

    filt = HistogramFilter(ShiftTransition(0.0), Spy())
    env = envs.TactileLocalizationEnv(filter=filt, transition_noise=0.5, record=True)
    env.reset(seed=0)
    obs, *_ = env.step(envs.SOUTH)
    assert len(calls) == 5
    for m, (o, a) in enumerate(calls):
        assert o.shape == (1, 16, 2) and o.dtype == torch.float32 and a.tolist() == [envs.SOUTH]
        np.testing.assert_array_equal(o[0].numpy(), obs["tactile"][m])


def test_reset_rows_is_exact_for_histogram_filters():
    filt = HistogramFilter(ShiftTransition(0.1), UniformObservation())
    images = torch.rand(4, 16, 16)
    filt.reset(images)
    for a in (0, 2, 2, 1):
        filt.step(torch.zeros(4, 3, 2), torch.full((4,), a))
    before = filt.log_belief.clone()
    images[2] = torch.rand(16, 16)
    reset_rows(filt, [2], images)
    after = filt.log_belief
    assert torch.equal(after[[0, 1, 3]], before[[0, 1, 3]])
    assert torch.allclose(after[2], torch.full((16, 16), -math.log(256)))
    assert torch.equal(filt.image[2], images[2])


@pytest.mark.parametrize("preset", ["mesh", "cluttered"])
def test_presets_always_find_room(preset):
    # five 12-20 cm meshes can jam sequential placement; the sampler then redraws the scene
    for seed in range(300):
        assert len(sample_scene(preset, np.random.default_rng(seed)).objects) == envs.PRESETS[preset]
