"""A re-placed tabletop model is the model a fresh compile of the same scene gives, field for field.

The preset environments compile one model per row and re-place its objects every episode
(:mod:`envs.sim.placement`); this is what makes that exact: every array of the model, and every
scalar of ``opt`` and ``stat``, equals a fresh compile's, bit for bit.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from envs import sim
from envs.scene import Primitive, Scene, sample_scene
from envs.sim.placement import PrimitivePlacer


def _fields(m: mujoco.MjModel) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(m):
        if name.startswith("_"):
            continue
        try:
            v = getattr(m, name)
        except Exception:  # noqa: BLE001 (properties MuJoCo cannot read on this model)
            continue
        if isinstance(v, np.ndarray):
            out[name] = v.copy()
    for group in ("opt", "stat"):
        g = getattr(m, group)
        for name in dir(g):
            if not name.startswith("_"):
                v = getattr(g, name)
                if isinstance(v, int | float | np.ndarray):
                    out[f"{group}.{name}"] = np.array(v)
    return out


def _assert_same_model(a: mujoco.MjModel, b: mujoco.MjModel) -> None:
    fa, fb = _fields(a), _fields(b)
    assert sorted(fa) == sorted(fb)
    differ = [k for k in fa if fa[k].shape != fb[k].shape or not np.array_equal(fa[k], fb[k])]
    assert not differ, f"fields differ from a fresh compile: {differ}"


@pytest.mark.parametrize("preset", ["uncluttered", "cluttered"])
def test_placed_model_equals_fresh_compile(preset):
    cam = sim.Camera(64)
    rng = np.random.default_rng(7)
    model = sim.compile_spec(sim.scene_spec(sample_scene(preset, rng), cam))
    placer = PrimitivePlacer(model)
    kinds = set()
    for _ in range(40):
        scene = sample_scene(preset, rng)
        kinds |= {o.type for o in scene.objects}
        placer.place(model, scene)
        _assert_same_model(model, sim.compile_spec(sim.scene_spec(scene, cam)))
    assert kinds == {"box", "cylinder", "sphere", "capsule", "ellipsoid"}


def test_placed_model_steps_like_fresh_compile():
    """The same touches on a re-placed and on a freshly compiled model: the same states, bit for bit."""
    cam = sim.Camera(64)
    rng = np.random.default_rng(3)
    placed = sim.compile_spec(sim.scene_spec(sample_scene("cluttered", rng), cam))
    scene = sample_scene("cluttered", rng)
    PrimitivePlacer(placed).place(placed, scene)
    fresh = sim.compile_spec(sim.scene_spec(scene, cam))
    outs, depths = [], []
    for m in (placed, fresh):
        d, lay = mujoco.MjData(m), sim.layout(m)
        depths.append(sim.capture_depth(m, d, lay, 64))
        sim.set_hand(m, d, lay, np.array([-0.3, 0.0, sim.HAND_HEIGHT]))
        state = sim.get_state(m, d, lay)
        path = np.linspace([-0.3, 0.0], [0.3, 0.05], 400)
        mocap = np.concatenate([path, np.full((400, 1), sim.HAND_HEIGHT)], axis=1)[None]
        stepper = sim.Stepper()
        outs.append(stepper.run([m], state[None], mocap))
        stepper.close()
    np.testing.assert_array_equal(depths[0], depths[1])
    np.testing.assert_array_equal(outs[0], outs[1])
    assert np.abs(outs[0][0, :, 1 + lay.nq + np.array(lay.finger_dof)]).max() > 0.1  # it touched


def test_placer_refuses_other_scenes():
    cam = sim.Camera(64)
    rng = np.random.default_rng(0)
    model = sim.compile_spec(sim.scene_spec(sample_scene("uncluttered", rng), cam))
    placer = PrimitivePlacer(model)
    with pytest.raises(ValueError, match="expected a scene of 4 primitives"):
        placer.place(model, sample_scene("cluttered", rng))
    with pytest.raises(ValueError, match="expected a scene of 4 primitives"):
        placer.place(model, Scene([Primitive("box", (0.02, 0.02, 0.02), (0.0, 0.0))]))


def test_static_inertia_is_never_read():
    """The objects' fixed explicit inertial (what makes placement possible) changes no depth image and no
    state: the same touches with the inertia MuJoCo derives from the geoms give the same bits."""
    cam = sim.Camera(64)
    scene = sample_scene("cluttered", np.random.default_rng(11))
    derived_spec = sim.scene_spec(scene, cam)
    for k in range(len(scene.objects)):
        body = derived_spec.body(f"object{k}")  # as scene_spec built the objects before
        body.explicitinertial = False
        body.mass = 0.0
        body.ipos = [math.nan, 0.0, 0.0]  # MjSpec's "not given"
        body.inertia = [0.0, 0.0, 0.0]
    derived = sim.compile_spec(derived_spec)
    explicit = sim.compile_spec(sim.scene_spec(scene, cam))
    b = explicit.body("object0").id
    assert derived.body_mass[b] != explicit.body_mass[b]  # the two models do differ there
    outs, depths = [], []
    for m in (derived, explicit):
        d, lay = mujoco.MjData(m), sim.layout(m)
        depths.append(sim.capture_depth(m, d, lay, 64))
        states, controls = [], []
        for y in np.linspace(-0.25, 0.25, 6):  # sweeps across the table, most of them over objects
            sim.set_hand(m, d, lay, np.array([-0.3, y, sim.HAND_HEIGHT]))
            states.append(sim.get_state(m, d, lay))
            path = np.linspace([-0.3, y], [0.3, y], 500)
            controls.append(np.concatenate([path, np.full((500, 1), sim.HAND_HEIGHT)], axis=1))
        stepper = sim.Stepper()
        outs.append(stepper.run([m] * 6, np.stack(states), np.stack(controls)))
        stepper.close()
    np.testing.assert_array_equal(depths[0], depths[1])
    np.testing.assert_array_equal(outs[0], outs[1])
    qv = 1 + lay.nq + np.array(lay.finger_dof)
    assert (np.abs(outs[0][:, :, qv]).max(axis=(1, 2)) > 0.1).sum() >= 3  # most sweeps touched something
