"""The procedural mesh set: generation, shipped decompositions, and how MuJoCo collides them."""

from __future__ import annotations

import shutil

import mujoco
import numpy as np
import pytest
import trimesh

from analysis import build_meshes
from envs import meshes as M

CM = 0.01
FINGER_RADIUS = 0.5 * CM
FINGER_TIP = 1.5 * CM  # above the tray's 1 cm floor, so a fingertip can cross the tray's inside


# ---------------------------------------------------------------------------------------------
# helpers


def _hull_mesh(spec: mujoco.MjSpec, body, asset: M.MeshAsset, name: str):
    """One mesh geom holding the whole mesh: MuJoCo collides it as its convex hull."""
    m = spec.add_mesh()
    m.name = name
    m.uservert = asset.mesh.vertices.ravel()
    m.userface = asset.mesh.faces.ravel()
    g = body.add_geom()
    g.name = name
    g.type = mujoco.mjtGeom.mjGEOM_MESH
    g.meshname = name
    return g


def _probe_scene(asset: M.MeshAsset, probe: str):
    """Parts on one static body, the single-geom hull on another, and a mocap probe."""
    spec = mujoco.MjSpec()
    M.add_mesh_to_body(spec, spec.worldbody.add_body(name="obj"), asset, prefix="obj_")
    _hull_mesh(spec, spec.worldbody.add_body(name="hullbody"), asset, "hull")
    pb = spec.worldbody.add_body(name="probe", mocap=True)
    g = pb.add_geom()
    g.name = "probe"
    if probe == "finger":  # vertical capsule from the fingertip up past every object
        top = 0.2
        g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
        g.size = [FINGER_RADIUS, (top - FINGER_TIP - FINGER_RADIUS) / 2, 0]
        g.pos = [0, 0, (top + FINGER_TIP + FINGER_RADIUS) / 2]
    else:
        g.type = mujoco.mjtGeom.mjGEOM_SPHERE
        g.size = [1 * CM, 0, 0]
    model = spec.compile()
    data = mujoco.MjData(model)
    gid = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
    parts = [gid(f"obj_geom{k}") for k in range(len(asset.parts))]
    return model, data, gid("probe"), gid("hull"), parts


def _distances(model, data, probe, hull, parts, xyz) -> tuple[float, float]:
    """(signed distance probe-hull, min signed distance probe-parts); negative = penetration."""
    data.mocap_pos[0] = xyz
    mujoco.mj_kinematics(model, data)
    d_hull = mujoco.mj_geomDistance(model, data, hull, probe, 0.1, None)
    d_parts = min(mujoco.mj_geomDistance(model, data, g, probe, 0.1, None) for g in parts)
    return d_hull, d_parts


def _finger_surface(x: float, y: float, top: float) -> np.ndarray:
    """Points on the finger capsule's side and axis, from the tip to just above the object."""
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    zs = np.linspace(FINGER_TIP + FINGER_RADIUS, top, 3)
    ring = np.stack([x + FINGER_RADIUS * np.cos(ang), y + FINGER_RADIUS * np.sin(ang)], axis=1)
    side = np.column_stack([np.repeat(ring, len(zs), axis=0), np.tile(zs, len(ring))])
    axis = np.column_stack([np.full(len(zs) + 1, x), np.full(len(zs) + 1, y), np.r_[FINGER_TIP, zs]])
    return np.concatenate([side, axis])


# ---------------------------------------------------------------------------------------------
# the set and its generation


def test_twenty_distinct_names_in_library_order():
    assert len(M.MESH_NAMES) == 20
    assert len(set(M.MESH_NAMES)) == 20
    assert [a.name for a in M.mesh_library()] == list(M.MESH_NAMES)


def test_unknown_name_is_a_clear_error():
    with pytest.raises(KeyError, match="unknown mesh 'teapot'"):
        M.load_mesh("teapot")
    with pytest.raises(KeyError, match="expected one of"):
        M.generate_mesh("teapot")


@pytest.mark.parametrize("name", M.MESH_NAMES)
def test_generation_is_deterministic_and_matches_the_shipped_mesh(name):
    a, b = M.generate_mesh(name), M.generate_mesh(name)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    shipped = M.load_mesh(name)
    assert np.array_equal(shipped.mesh.faces, a.faces)
    np.testing.assert_allclose(shipped.mesh.vertices, a.vertices, rtol=0, atol=1e-12)
    _, meta = M.read_asset_file(M.asset_path(name))
    assert meta["generator_version"] == M.GENERATOR_VERSION
    assert meta["mesh_hash"] == M.mesh_hash(a)


@pytest.mark.parametrize("name", M.MESH_NAMES)
def test_meshes_are_closed_tabletop_objects_in_the_asset_frame(name):
    mesh = M.load_mesh(name).mesh
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    lo, hi = mesh.bounds
    assert lo[2] == 0.0
    np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-12)
    footprint = hi[:2] - lo[:2]
    assert 6 * CM <= footprint.max() <= 16 * CM and footprint.min() >= 6 * CM
    assert 4 * CM - 1e-12 <= hi[2] <= 12 * CM + 1e-12


def test_prism_volumes_equal_their_closed_forms():
    # (volume in cm^3) from the generators' dimensions
    u = 14 * 11 - 7 * 7.5
    tray = 14 * 14 * 4 - 12 * 12 * 3
    cross_area = 2 * 14 * 5 - 5 * 5
    expected = {
        "l_block": (100 - 36) * 6,
        "u_channel": u * 5,
        "tray": tray,
        "stepped_cross": cross_area * 4 + 3 * 3 * 8,
    }
    for name, vol in expected.items():
        assert M.generate_mesh(name).volume == pytest.approx(vol * CM**3, rel=1e-9), name
    # ring: a 48-gon of radius 7 minus a 32-gon of radius 4.5, 4 cm high
    ngon = lambda n, r: 0.5 * n * r * r * np.sin(2 * np.pi / n)  # noqa: E731
    assert M.generate_mesh("ring").volume == pytest.approx(
        (ngon(48, 7) - ngon(32, 4.5)) * 4 * CM**3, rel=1e-9
    )


def test_triangulation_of_a_polygon_with_holes_covers_its_area():
    outer = M._circle(5.0, 40)
    holes = [M._circle(1.0, 12, (-2.5, 0.0)), M._rect(1.0, -1.0, 3.0, 2.0)]
    tri = M._triangulate(outer, holes)
    pts = np.concatenate([outer, *holes])
    a = pts[tri]
    areas = 0.5 * M._cross2(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0])
    assert np.all(areas > 0)  # counter-clockwise, none degenerate
    expected = M._signed_area(outer) - sum(abs(M._signed_area(h)) for h in holes)
    assert areas.sum() == pytest.approx(expected, rel=1e-12)
    assert len(tri) == len(pts) - 2 + 2 * len(holes)


def test_tiered_prism_rejects_invalid_regions():
    sq = M._rect(-1, -1, 1, 1)
    with pytest.raises(ValueError, match="positive height"):
        M._tiered_prism(M._Region(sq, 0.0))
    with pytest.raises(ValueError, match="differ from its parent"):
        M._tiered_prism(M._Region(M._rect(-3, -3, 3, 3), 2.0, (M._Region(sq, 2.0),)))


# ---------------------------------------------------------------------------------------------
# shipped assets


def test_shipped_assets_are_small_and_parts_are_convex():
    sizes = [M.asset_path(n).stat().st_size for n in M.MESH_NAMES]
    assert sum(sizes) < 2 * 1024 * 1024
    for asset in M.mesh_library():
        assert 2 <= len(asset.parts) <= 12, asset.name
        for p in asset.parts:
            assert p.is_watertight and p.volume > 0
            assert p.volume == pytest.approx(p.convex_hull.volume, rel=1e-9)


def test_a_stale_or_damaged_asset_is_detected(tmp_path):
    src = M.asset_path("l_block")
    with np.load(src, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    data["generator_version"] = np.array("tabletop-meshes-0")
    stale = tmp_path / "l_block.npz"
    np.savez_compressed(stale, **data)
    with pytest.raises(ValueError, match="--rebuild"):
        M.load_asset(stale, "l_block")
    with pytest.raises(ValueError, match="holds mesh 'l_block', expected 'ring'"):
        M.load_asset(shutil.copy(src, tmp_path / "copy.npz"), "ring")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(src.read_bytes()[:200])
    with pytest.raises(ValueError, match="cannot read"):
        M.load_asset(truncated)
    with pytest.raises(FileNotFoundError, match="missing"):
        M.load_asset(tmp_path / "nope.npz")


def test_check_command_finds_the_shipped_assets_current(capsys):
    assert M.stale_assets() == []
    assert build_meshes.main(["--check"]) == 0
    assert "20/20 assets current" in capsys.readouterr().out


def test_a_stale_asset_fails_the_check(tmp_path, monkeypatch, capsys):
    assets = tmp_path / "meshes"
    shutil.copytree(M.ASSET_DIR, assets)
    with np.load(assets / "mug.npz", allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    data["mesh_hash"] = np.array("0" * 64)
    np.savez(assets / "mug.npz", **data)
    (assets / "tray.npz").unlink()
    monkeypatch.setattr(M, "ASSET_DIR", assets)
    assert M.stale_assets() == ["mug", "tray"]
    assert build_meshes.main(["--check"]) == 1
    assert capsys.readouterr().out.splitlines()[-1] == "stale or missing: mug, tray"


def test_the_command_line_refuses_what_it_cannot_do(capsys):
    for argv, words in (([], "nothing to do"), (["--rebuild", "--only", "teapot"], "--only: unknown mesh"),
                        (["--only", "mug"], "add --rebuild")):  # fmt: skip
        with pytest.raises(SystemExit) as exit_:
            build_meshes.main(argv)
        assert exit_.value.code == 2
        err = capsys.readouterr().err
        assert err.startswith("python -m analysis.build_meshes: error: ") and words in err, err


# ---------------------------------------------------------------------------------------------
# non-convexity and the decomposition


@pytest.mark.parametrize("name", M.MESH_NAMES)
def test_mesh_is_non_convex(name):
    assert M.load_mesh(name).hull_volume_ratio < 0.9


def test_winding_number_and_convex_containment_on_a_box():
    box = trimesh.creation.box((2.0, 2.0, 2.0))
    pts = np.array([[0, 0, 0], [0.9, -0.9, 0.5], [1.1, 0, 0], [0, 0, -3]], dtype=float)
    np.testing.assert_allclose(M.winding_number(box, pts), [1, 1, 0, 0], atol=1e-9)
    assert M.inside_convex(box, pts).tolist() == [True, True, False, False]


@pytest.mark.parametrize("name", M.MESH_NAMES)
def test_union_of_parts_approximates_the_mesh(name):
    """Monte Carlo over the bounding box: the parts cover the mesh and leave its concavities empty.

    recall = P(in parts | in mesh), precision = P(in mesh | in parts), and free = P(outside all
    parts | inside the hull but outside the mesh), the last being what a hull would get wrong.
    """
    asset = M.load_mesh(name)
    lo, hi = asset.mesh.bounds
    pts = np.random.default_rng(0).uniform(lo, hi, size=(3000, 3))
    in_mesh = M.inside_mesh(asset.mesh, pts)
    in_hull = M.inside_convex(asset.mesh.convex_hull, pts, tol=1e-12)
    in_parts = M.inside_parts(asset.parts, pts)
    gap = in_hull & ~in_mesh
    assert in_mesh.sum() > 300 and gap.sum() > 100
    assert (in_parts & in_mesh).sum() / in_mesh.sum() >= 0.98
    assert (in_parts & in_mesh).sum() / in_parts.sum() >= 0.93
    assert (~in_parts & gap).sum() / gap.sum() >= 0.9


def test_decompose_is_deterministic_and_reproduces_the_shipped_parts():
    mesh = M.generate_mesh("u_channel")
    a = M.decompose(mesh, threshold=M.DEFAULT_THRESHOLD, max_parts=M.DEFAULT_MAX_PARTS, seed=0)
    b = M.decompose(mesh, threshold=M.DEFAULT_THRESHOLD, max_parts=M.DEFAULT_MAX_PARTS, seed=0)
    assert len(a) == len(b) == 3  # two arms and the base
    for p, q in zip(a, b, strict=True):
        assert np.array_equal(p.vertices, q.vertices) and np.array_equal(p.faces, q.faces)
    shipped = M.load_mesh("u_channel").parts
    assert len(shipped) == len(a)
    for p, q in zip(a, shipped, strict=True):
        np.testing.assert_allclose(p.vertices, q.vertices, rtol=0, atol=1e-9)


def test_decompose_rejects_bad_input():
    mesh = M.generate_mesh("l_block")
    with pytest.raises(TypeError, match="trimesh.Trimesh"):
        M.decompose(np.zeros((4, 3)))
    bad = trimesh.Trimesh(mesh.vertices.copy(), mesh.faces.copy(), process=False)
    bad.vertices[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        M.decompose(bad)
    with pytest.raises(ValueError, match="threshold"):
        M.decompose(mesh, threshold=0.0)
    with pytest.raises(ValueError, match="max_parts"):
        M.decompose(mesh, max_parts=0)


# ---------------------------------------------------------------------------------------------
# MuJoCo


def _free_probe_contacts(asset: M.MeshAsset, as_hull: bool, centre) -> int:
    """Contacts of a free 1 cm sphere with the object (parts, or one hull geom), after mj_forward."""
    spec = mujoco.MjSpec()
    obj = spec.worldbody.add_body(name="obj")
    if as_hull:
        _hull_mesh(spec, obj, asset, "hull")
    else:
        M.add_mesh_to_body(spec, obj, asset, prefix="obj_")
    probe = spec.worldbody.add_body(name="probe", pos=list(centre))
    probe.add_freejoint()
    g = probe.add_geom()
    g.type = mujoco.mjtGeom.mjGEOM_SPHERE
    g.size = [1 * CM, 0, 0]
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert model.ngeom == (1 if as_hull else len(asset.parts)) + 1
    return int(data.ncon)


@pytest.mark.parametrize(
    ("name", "inside", "clearance", "intrusion"),
    [
        # middle of the U's gap: 3.5 cm to either arm, 3.75 cm to the base; CoACD cuts it exactly
        ("u_channel", (0.0, 1.75 * CM, 2.5 * CM), 3.5 * CM, 0.1 * CM),
        # centre of the ring's hole: the 32-gon's inscribed radius 4.5 cos(pi / 32) cm. CoACD's
        # axis-aligned cuts leave parts whose flat inner faces cut chords across the hole's
        # rim (measured: 5.1 mm deep at the nearest point)
        ("ring", (0.0, 0.0, 2.0 * CM), 4.5 * np.cos(np.pi / 32) * CM, 0.6 * CM),
    ],
)
def test_mujoco_collides_the_parts_not_the_hull(name, inside, clearance, intrusion):
    asset = M.load_mesh(name)
    # a free sphere in the concavity touches nothing, while the same sphere against one hull geom does
    assert _free_probe_contacts(asset, as_hull=False, centre=inside) == 0
    assert _free_probe_contacts(asset, as_hull=True, centre=inside) > 0
    model, data, probe, hull, parts = _probe_scene(asset, "sphere")
    d_hull, d_parts = _distances(model, data, probe, hull, parts, inside)
    assert d_hull < -1 * CM
    assert clearance - 1 * CM - intrusion <= d_parts <= clearance - 1 * CM + 1e-6
    # and the parts are solid where the mesh is: a sphere in the material collides
    solid = (5.25 * CM, 0.0, 2.5 * CM) if name == "u_channel" else (5.75 * CM, 0.0, 2.0 * CM)
    assert _free_probe_contacts(asset, as_hull=False, centre=solid) > 0


@pytest.mark.parametrize("name", M.MESH_NAMES)
def test_a_finger_fits_in_every_mesh_where_its_hull_would_stop_it(name):
    """Sweep a vertical finger capsule over a 5 mm grid around the mesh: somewhere inside the hull
    the finger must be clear of all parts and of the mesh itself, and parts and mesh must agree on
    contact almost everywhere.

    The generators put straight edges on multiples of 0.5 mm; the grid is offset by 1.85 mm so no
    finger position is exactly tangent to one (where "touching" is a coin toss).
    """
    asset = M.load_mesh(name)
    model, data, probe, hull, parts = _probe_scene(asset, "finger")
    lo, hi = asset.mesh.bounds
    step = 0.5 * CM
    xs = np.arange(lo[0] - CM, hi[0] + CM, step) + 0.185 * CM
    ys = np.arange(lo[1] - CM, hi[1] + CM, step) + 0.185 * CM
    grid = np.array([(x, y) for x in xs for y in ys])
    d = np.array([_distances(model, data, probe, hull, parts, (x, y, 0.0)) for x, y in grid])
    hull_only = (d[:, 0] < 0) & (d[:, 1] > 0)
    assert hull_only.sum() * step**2 >= 5 * CM**2  # at least 5 cm^2 of finger positions
    # the mesh's own answer, from points on the finger's surface (every other grid cell, for speed)
    sub = np.arange(0, len(grid), 2)
    pts = np.stack([_finger_surface(x, y, hi[2] + 0.2 * CM) for x, y in grid[sub]])
    mesh_touch = M.inside_mesh(asset.mesh, pts.reshape(-1, 3)).reshape(len(sub), -1).any(axis=1)
    parts_touch = d[sub, 1] < 0
    assert not mesh_touch[hull_only[sub]].any()
    assert (mesh_touch == parts_touch).mean() >= 0.95


def test_add_mesh_to_body_places_and_scales_the_parts():
    asset = M.load_mesh("u_channel")
    for scale in (1.0, 1.5):
        spec = mujoco.MjSpec()
        body = spec.worldbody.add_body(name="obj", pos=[0.1, -0.2, 0.0], quat=[1, 0, 0, 0])
        geoms = M.add_mesh_to_body(spec, body, asset, scale=scale, prefix="u_", rgba=(0.2, 0.4, 0.6, 1.0))
        assert len(geoms) == len(asset.parts)
        model = spec.compile()
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        assert model.nmesh == len(asset.parts) and model.ngeom == len(asset.parts)
        np.testing.assert_allclose(model.geom_rgba[0], [0.2, 0.4, 0.6, 1.0], rtol=1e-6)

        def top(x, y, model=model, data=data):
            gid = np.zeros(1, np.int32)
            dist = mujoco.mj_ray(
                model, data, np.array([0.1 + x, -0.2 + y, 1.0]), np.array([0, 0, -1.0]), None, 1, -1, gid
            )
            return None if dist < 0 else 1.0 - dist

        assert top(5.25 * CM * scale, 0.0) == pytest.approx(5 * CM * scale, abs=1e-6)  # an arm
        assert top(0.0, 1.75 * CM * scale) is None  # the gap, down to the table
        assert top(0.0, -4.0 * CM * scale) == pytest.approx(5 * CM * scale, abs=1e-6)  # the base


def test_add_mesh_to_body_rejects_bad_arguments():
    asset = M.load_mesh("l_block")
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="obj")
    M.add_mesh_to_body(spec, body, asset, prefix="a_")
    with pytest.raises(ValueError, match="already in the spec"):
        M.add_mesh_to_body(spec, body, asset, prefix="a_")
    with pytest.raises(ValueError, match="scale"):
        M.add_mesh_to_body(spec, body, asset, prefix="b_", scale=0.0)
    with pytest.raises(ValueError, match="scale"):
        M.add_mesh_to_body(spec, body, asset, prefix="b_", scale=float("nan"))
    with pytest.raises(ValueError, match="rgba"):
        M.add_mesh_to_body(spec, body, asset, prefix="b_", rgba=(1, 0, 0))
    with pytest.raises(ValueError, match="prefix"):
        M.add_mesh_to_body(spec, body, asset, prefix="")
    with pytest.raises(TypeError, match="MjSpec"):
        M.add_mesh_to_body(None, body, asset, prefix="b_")
    assert spec.compile().ngeom == len(asset.parts)  # the failed calls added nothing


# ---------------------------------------------------------------------------------------------
# user meshes


def test_user_mesh_is_normalised_decomposed_once_and_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("TACTILE_BAYES_CACHE", str(tmp_path / "cache"))
    assert M.cache_dir() == tmp_path / "cache"
    src = M.generate_mesh("chevron")
    moved = trimesh.Trimesh(src.vertices + [0.3, -0.2, 0.05], src.faces, process=False)
    first = M.user_mesh_asset(moved, name="mine")
    np.testing.assert_allclose(first.mesh.vertices, src.vertices, atol=1e-12)
    assert 1 <= len(first.parts) <= M.DEFAULT_MAX_PARTS and first.name == "mine"
    assert len(list((tmp_path / "cache" / "meshes").glob("user_*.npz"))) == 1

    path = tmp_path / "chevron.ply"
    moved.export(path)
    from_file = M.user_mesh_asset(path)
    assert from_file.name == "chevron"
    assert len(list((tmp_path / "cache" / "meshes").glob("user_*.npz"))) <= 2

    def no_coacd(*args, **kwargs):
        raise AssertionError("a cached mesh was decomposed again")

    monkeypatch.setattr(M, "decompose", no_coacd)
    again = M.user_mesh_asset(path)
    assert len(again.parts) == len(from_file.parts)
    for p, q in zip(again.parts, from_file.parts, strict=True):
        assert np.array_equal(p.vertices, q.vertices) and np.array_equal(p.faces, q.faces)
    with pytest.raises(AssertionError, match="decomposed again"):  # other settings: not a cache hit
        M.user_mesh_asset(path, threshold=0.1)


def test_user_mesh_bad_input(tmp_path):
    with pytest.raises(FileNotFoundError, match="no file"):
        M.user_mesh_asset(tmp_path / "missing.obj", cache=tmp_path)
    with pytest.raises(TypeError, match="path or a trimesh.Trimesh"):
        M.user_mesh_asset(42, cache=tmp_path)
    flat = trimesh.Trimesh(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]],
        [[0, 1, 2], [1, 3, 2], [0, 2, 1], [1, 2, 3]],
        process=False,
    )
    with pytest.raises(ValueError, match="flat"):
        M.user_mesh_asset(flat, cache=tmp_path)
