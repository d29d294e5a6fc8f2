"""Physics of the tabletop environments: fingers, hand tracking, static objects, camera and projection."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import envs
from analysis.evaluate import CONTACT_SPEED
from envs import MeshObject, Primitive, Scene, sim
from tactile_bayes.actions import EAST, NORTH, SOUTH, WEST

BOX = Primitive("box", (0.04, 0.04, 0.03), (0.0, 0.0))


def _walk_to(env, info, target):
    """Greedy 5-pixel moves until the pixel is within 2 of ``target`` in each axis."""
    obs = None
    for _ in range(40):
        dr, dc = np.asarray(target) - info["pixel"]
        if abs(dr) <= 2 and abs(dc) <= 2:
            break
        a = (SOUTH if dr > 0 else NORTH) if abs(dr) > 2 else (EAST if dc > 0 else WEST)
        obs, _, term, trunc, info = env.step(a)
        assert not (term or trunc)
    return obs, info


def test_fingers_read_zero_in_free_space_and_deflect_on_contact():
    env = envs.TactileLocalizationEnv(scene=Scene([BOX]), max_steps=200, filter="uniform")  # physics only: no success
    _, info = env.reset(seed=3)
    # the box spans pixels 28..35; go to its left, clear of it, on the row of its centre
    obs, info = _walk_to(env, info, (31, 8))
    free = []
    for a in (NORTH, SOUTH, WEST, EAST, SOUTH, NORTH):  # direction changes: no inertial kick either
        obs, _, _, _, info = env.step(a)
        free.append(np.abs(obs["tactile"]).max())
        # the info's contact signal is the same readings' peak, noise-free: nothing in free space
        assert info["peak_finger_speed"] == pytest.approx(free[-1], abs=1e-6)
    assert max(free) < 1e-3, free
    readings, speeds = [], []
    for _ in range(8):  # sweep EAST across the box
        obs, _, term, trunc, info = env.step(EAST)
        readings.append(obs["tactile"])
        speeds.append(info["peak_finger_speed"])
        if term or trunc:
            break
    r = np.concatenate(readings)  # (moves, tau, 2)
    peak = np.abs(r).max(axis=(0, 1))
    assert (peak > 0.5).all(), peak  # both fingers deflect by > 0.5 rad/s while climbing / dropping
    np.testing.assert_allclose(speeds, [np.abs(x).max() for x in readings], rtol=1e-6)
    assert max(speeds) > 100 * CONTACT_SPEED and max(free) < CONTACT_SPEED  # evaluate's touch count
    # climbing the near face turns the fingers backwards (negative about the hinge axis), as a signed signal
    assert r.min(axis=(0, 1)).max() < -0.5


def test_hand_tracks_its_path_under_contact():
    env = envs.TactileLocalizationEnv(scene="cluttered", max_steps=32, transition_noise=0.2, filter="uniform")
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=5)
    worst = 0.0
    for _ in range(60):
        _, _, term, trunc, info = env.step(int(rng.integers(4)))
        assert "sim_error" not in info
        worst = max(worst, info["max_tracking_error_px"])
        # independently: the simulated hand base projects onto the reported pixel
        core = env.unwrapped._core
        lay = core.rows[0].layout
        hand = env.unwrapped.sim_state()[lay.state_qpos(lay.hand_qpos) :][:3]
        px = env.unwrapped.world_to_pixel(hand[None])[0]
        assert np.abs(px - info["pixel"]).max() < 0.05
        if term or trunc:
            env.reset()
    assert worst < 0.05  # pixels; 1 px = 9 mm at the hand's plane


def test_objects_are_static_and_never_move():
    env = envs.TactileLocalizationEnv(scene="cluttered")
    env.reset(seed=2)
    m = env.unwrapped.model
    lay = env.unwrapped._core.rows[0].layout
    assert len(lay.object_bodies) == 10
    for b in lay.object_bodies:
        assert m.body_jntnum[b] == 0 and m.body_weldid[b] == 0  # no joints, welded to the world
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    before = d.xpos[list(lay.object_bodies)].copy()
    rng = np.random.default_rng(1)
    for _ in range(10):
        env.step(int(rng.integers(4)))
    mujoco.mj_setState(m, d, env.unwrapped.sim_state(), mujoco.mjtState.mjSTATE_FULLPHYSICS)
    mujoco.mj_forward(m, d)
    np.testing.assert_array_equal(d.xpos[list(lay.object_bodies)], before)


def test_sensor_is_disabled_while_stepping():
    env = envs.TactileLocalizationEnv(scene="uncluttered")
    env.reset(seed=0)
    m = env.unwrapped.model
    assert m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    assert m.sensor("depth").dim[0] == 64 * 64


def test_projection_agrees_with_the_depth_image():
    obj = Primitive("box", (0.05, 0.03, 0.04), (0.1, -0.07), yaw=0.0)
    env = envs.TactileLocalizationEnv(scene=Scene([obj]))
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    depth = obs["depth"]
    top = 2 * obj.size[2]
    expected = top / sim.DEPTH_MAX_HEIGHT
    mask = np.isclose(depth, expected, atol=1e-5)
    rows, cols = np.nonzero(mask)
    # corners of the box's top face, projected: the lit pixels lie within the projected rectangle
    x, y = obj.position
    hx, hy, _ = obj.size
    corners = np.array([[x - hx, y + hy, top], [x + hx, y - hy, top]])
    (r0, c0), (r1, c1) = u.world_to_pixel(corners)
    assert rows.min() >= np.floor(r0 + 0.5) and rows.max() <= np.ceil(r1 - 0.5)
    assert cols.min() >= np.floor(c0 + 0.5) and cols.max() <= np.ceil(c1 - 0.5)
    assert abs(rows.min() - r0) < 1.0 and abs(rows.max() - r1) < 1.0
    assert abs(cols.min() - c0) < 1.0 and abs(cols.max() - c1) < 1.0
    # the exact depth at a pixel centre equals the plane depth of the surface hit there
    centre = np.rint(u.world_to_pixel([[x, y, top]])[0]).astype(int)
    assert abs(u.depth_metric[centre[0], centre[1]] - (sim.CAMERA_HEIGHT - top)) < 1e-9
    # the rest is table
    assert np.allclose(depth[~mask & (depth < expected - 1e-3)], 0.0, atol=1e-5)


def test_world_to_pixel_and_back():
    env = envs.TactileLocalizationEnv()
    u = env.unwrapped
    px = np.array([[0.0, 0.0], [31.5, 31.5], [63.0, 10.0], [-3.0, 70.0]])
    for h in (0.0, sim.HAND_HEIGHT, 0.05):
        w = u.pixel_to_world(px, height=h)
        np.testing.assert_allclose(w[:, 2], h)
        np.testing.assert_allclose(u.world_to_pixel(w), px, atol=1e-9)
    # p ~ M_int M_ext P_w
    p = np.array([0.1, -0.2, 0.03, 1.0])
    uvw = u.intrinsic_matrix @ u.extrinsic_matrix @ p
    np.testing.assert_allclose(u.world_to_pixel(p[None, :3])[0], [uvw[1] / uvw[2], uvw[0] / uvw[2]])
    # image axes: EAST is +x, NORTH is +y, 1 cm per pixel at the table
    assert u.pixel_to_world([[10, 20]], 0.0)[0, 0] < u.pixel_to_world([[10, 21]], 0.0)[0, 0]
    assert u.pixel_to_world([[10, 20]], 0.0)[0, 1] > u.pixel_to_world([[11, 20]], 0.0)[0, 1]
    assert u.camera.pitch(0.0) == pytest.approx(0.01)


def test_depth_image_is_taken_without_the_gripper():
    env = envs.TactileLocalizationEnv(scene=Scene([far_sphere()]))
    u = env.unwrapped
    sc = np.rint(u.world_to_pixel([[0.25, 0.25, 0.0]])[0])
    rr, cc = np.mgrid[0:64, 0:64]
    away = (rr - sc[0]) ** 2 + (cc - sc[1]) ** 2 > 5**2
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        assert np.abs(obs["depth"][away]).max() < 1e-9  # table only: no hand, no fingers
        assert obs["depth"][~away].max() > 0.3  # the sphere is there
        # the same rangefinder with the hand left where it is (at its start pixel) does see it
        m, d = u.model, u.data
        m.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        mujoco.mj_forward(m, d)
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        seen = sim.normalise_depth(d.sensordata[: 64 * 64].reshape(64, 64))
        r, c = info["pixel"]
        assert seen[max(r - 2, 0) : r + 3, max(c - 2, 0) : c + 3].max() == 1.0  # the palm, 17 cm up, clipped


def test_finger_geometry_matches_the_simulated_fingertips():
    env = envs.TactileLocalizationEnv(scene=Scene([far_sphere()]))
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    fg = u.finger_geometry
    m, d = u.model, u.data  # at reset: hand at the start pixel, fingers at rest
    tips = np.stack([d.geom_xpos[m.geom(f"finger{i}_tip").id] for i in range(2)])
    np.testing.assert_allclose(tips[:, 2], fg["tip_height_m"], atol=1e-6)
    r, c = info["pixel"]
    np.testing.assert_allclose(u.world_to_pixel(tips), fg["tip_pixels"][r, c], atol=1e-4)
    assert fg["tip_height_norm"] == pytest.approx(fg["tip_height_m"] / sim.DEPTH_MAX_HEIGHT)
    assert 0.4 < fg["tip_radius_px"] < 1.0


def far_sphere():
    return Primitive("sphere", (0.03,), (0.25, 0.25))


def test_start_pixel_keeps_the_fingers_out_of_objects():
    env = envs.TactileLocalizationEnv(scene="cluttered")
    for seed in range(8):
        env.reset(seed=seed)
        u = env.unwrapped
        lay = u._core.rows[0].layout
        assert not sim.fingers_touch_objects(u.model, u.data, lay)


def test_mesh_collides_as_its_decomposition_not_its_hull():
    """Over the hole of the ring both fingertips are inside the ring's convex hull but clear of its parts."""
    ring = MeshObject(mesh="ring", position=(0.0, 0.0))
    env = envs.TactileLocalizationEnv(scene=Scene([ring]))
    env.reset(seed=0)
    u = env.unwrapped
    lay = u._core.rows[0].layout
    hand = np.array([0.0, -0.006, sim.HAND_HEIGHT])
    sim.set_hand(u.model, u.data, lay, hand)
    assert not sim.fingers_touch_objects(u.model, u.data, lay)
    # the same object collided through one mesh geom (MuJoCo's convex hull) does touch there
    spec = sim.base_spec(sim.Camera(64))
    body = spec.worldbody.add_body(name="object0", pos=[0.0, 0.0, 0.0])
    mesh = spec.add_mesh(name="ring_whole")
    mesh.uservert = np.asarray(ring.asset.mesh.vertices).ravel()
    mesh.userface = np.asarray(ring.asset.mesh.faces).ravel()
    g = body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="ring_whole")
    sim.set_contact(g, (1, 2))
    hull_model = sim.compile_spec(spec)
    hd = mujoco.MjData(hull_model)
    sim.set_hand(hull_model, hd, sim.layout(hull_model), hand)
    assert sim.fingers_touch_objects(hull_model, hd, sim.layout(hull_model))
    # and the depth image sees the hole: the table shows through at the ring's centre
    centre = np.rint(u.world_to_pixel([[0.0, 0.0, 0.0]])[0]).astype(int)
    assert u.depth_metric[centre[0], centre[1]] == pytest.approx(sim.CAMERA_HEIGHT, abs=1e-6)


def test_mesh_preset_places_five_library_meshes():
    env = envs.TactileLocalizationEnv(scene="mesh")
    obs, _ = env.reset(seed=4)
    u = env.unwrapped
    assert len(u.scene.objects) == 5 and all(isinstance(o, MeshObject) for o in u.scene.objects)
    m = u.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    on_table = [b for b in range(m.nbody) if m.body(b).name.startswith("mesh_") and abs(d.xpos[b, 0]) < 1]
    assert len(on_table) == 5
    # every placed mesh shows in the depth image within its projected footprint, as tall as it is (4-12 cm)
    rr, cc = np.mgrid[0:64, 0:64]
    for o in u.scene.objects:
        r, c = u.world_to_pixel([[*o.position, 0.0]])[0]
        disk = (rr - r) ** 2 + (cc - c) ** 2 <= (o.footprint_radius / 0.01 + 1) ** 2
        top = obs["depth"][disk].max() * sim.DEPTH_MAX_HEIGHT
        assert 0.04 <= o.height <= 0.12
        assert 0.8 * o.height < top <= o.height + 1e-6
    # the moved (static) library bodies collide where they now are: a fingertip centre inside one of an
    # object's convex parts is a contact
    from envs import meshes

    lay = u._core.rows[0].layout
    rng = np.random.default_rng(0)
    hits = 0
    for o in u.scene.objects:
        c, s = np.cos(-o.yaw), np.sin(-o.yaw)
        for _ in range(15):
            hand = np.array(
                [*(np.array(o.position) + rng.uniform(-1, 1, 2) * o.footprint_radius), sim.HAND_HEIGHT]
            )
            inside = False
            for i in range(2):
                tip = hand + sim.PIVOT_OFFSETS[i] - [0.0, 0.0, sim.FINGER_LENGTH]
                rx, ry = tip[:2] - o.position
                inside |= bool(
                    meshes.inside_parts(o.asset.parts, [[c * rx - s * ry, s * rx + c * ry, tip[2]]])[0]
                )
            if inside:
                sim.set_hand(m, u.data, lay, hand)
                assert sim.fingers_touch_objects(m, u.data, lay)
                hits += 1
    assert hits > 10
    # next episode: other meshes elsewhere, same model object
    env.reset(seed=5)
    assert u.model is m
