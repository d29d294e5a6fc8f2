"""A procedural set of 20 non-convex tabletop meshes and their convex decompositions for MuJoCo.

MuJoCo collides a mesh geom through the convex hull of its vertices, so a U-shaped object would
collide like a solid block and a finger passing through the U would be stopped by air. Each mesh
here is therefore decomposed (CoACD, Wei et al. 2022) into a few convex parts and added to a body as
one mesh geom per part; MuJoCo then collides the union of the parts, which follows the concavities.

The 20 shapes are made in code, deterministically, at tabletop scale (footprint 10-16 cm on its
long side and 6.4-14 cm on its short side, height 4-12 cm), and every one of them is non-convex as
seen from above (the view of the depth camera and the plane the fingers move in): L, U, T, E, H, S,
Y, V and cross shapes, a star, a cog, a C, a ring, a crescent, a horseshoe, an arrow, a mug with a
handle, a tray, a stepped cross and a bone.

Every shape is a "tiered prism" (a tree of nested polygons, each raised to its own height: a hole is
a region of height 0, a pocket a region lower than its parent, a boss one higher), built as a closed
2-manifold triangle mesh without any boolean library.

Thin round walls (a bowl, a hollow mug) are left out on purpose: CoACD cuts along axis-aligned
planes (its ``ComputeAxesAlignedClippingPlanes``), and within 12 parts its hulls of a thin round
wall fill the inside (measured on revolved bowls: 17-40% of the parts' volume lay outside the mesh,
12-26% of the bowl's hollow was covered); the tray keeps a rim, with straight walls that
axis-aligned cuts separate exactly.

Decomposition is slow (seconds per mesh), so the parts are shipped in ``envs/assets/meshes/*.npz``
and loading never runs CoACD. ``python -m analysis.build_meshes --rebuild`` regenerates them. Each file records
``GENERATOR_VERSION`` and a hash of the generated mesh, so a stale asset is detected at load time.

User meshes go through :func:`user_mesh_asset`, which decomposes them once (with a progress line on
stderr: it takes seconds to a minute) and caches the result in ``<cache>/meshes/user_<hash>.npz``, where
``<cache>`` is ``$TACTILE_BAYES_CACHE`` (default ``~/.cache/tactile_bayes``) and the hash covers the mesh
and the decomposition settings. Deleting cache files is always safe (they are rebuilt on next use);
``python -m analysis.build_meshes --clear-cache`` deletes them all.
"""

from __future__ import annotations

import functools
import hashlib
import os
import sys
import time
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from tactile_bayes.atomic import atomic_write
from tactile_bayes.cli import UserError

# Bump whenever a generator, the prism builder or the default decomposition settings change: the
# shipped assets then fail to load until ``python -m analysis.build_meshes --rebuild`` is run.
GENERATOR_VERSION = "tabletop-meshes-1"
ASSET_FORMAT = 1
ASSET_DIR = Path(__file__).resolve().parent / "assets" / "meshes"

# Default CoACD settings for the shipped set. threshold is CoACD's concavity bound on its internally
# normalised mesh; 0.04 keeps the gaps of the E (2.8 cm) and the mug's handle hole open while
# giving 2-12 parts per shape. max_parts caps the geoms per object because the environment builds
# one MuJoCo model per episode and narrow-phase cost grows with the number of geoms.
DEFAULT_THRESHOLD = 0.04
DEFAULT_MAX_PARTS = 12
DEFAULT_RESOLUTION = 2000
DEFAULT_PREPROCESS_RESOLUTION = 50


# --------------------------------------------------------------------------------------------------
# Data


@dataclass(frozen=True)
class MeshAsset:
    """A mesh object: its closed surface and its convex decomposition, both in metres.

    The frame is the object's own: resting on ``z = 0`` and centred on the origin in x and y
    (centre of the axis-aligned footprint box), so a scene places it by a position on the table
    and a yaw. :func:`load_mesh` caches and shares its assets: treat them as read-only (copy a
    trimesh before changing it).

    Attributes:
        name: the mesh's name (one of ``MESH_NAMES`` for the shipped set).
        mesh: the closed (watertight) surface, used for drawing and for volume measures.
        parts: the convex parts of the decomposition; MuJoCo collides their union.
    """

    name: str
    mesh: trimesh.Trimesh
    parts: list[trimesh.Trimesh] = field(repr=False)

    @property
    def hull_volume_ratio(self) -> float:
        """volume(mesh) / volume(convex hull(mesh)); 1 for a convex shape."""
        return float(self.mesh.volume / self.mesh.convex_hull.volume)


# --------------------------------------------------------------------------------------------------
# 2-D polygons (all lengths in centimetres inside the generators, converted to metres at the end)


def _signed_area(poly: np.ndarray) -> float:
    """Shoelace formula: A = 1/2 sum_i (x_i y_{i+1} - x_{i+1} y_i); positive for counter-clockwise."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _ccw(poly: np.ndarray) -> np.ndarray:
    poly = np.asarray(poly, dtype=np.float64)
    return poly if _signed_area(poly) > 0 else poly[::-1].copy()


def _arc(center: tuple[float, float], radius: float, start: float, stop: float, n: int) -> np.ndarray:
    """``n`` points on a circular arc from angle ``start`` to ``stop`` (radians), both ends included."""
    t = np.linspace(start, stop, n)
    return np.stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)], axis=1)


def _circle(radius: float, n: int, center: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    t = np.arange(n) * (2.0 * np.pi / n)
    return np.stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)], axis=1)


def _rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """Twice the signed area of triangle (a, b, c): > 0 when c lies left of the line a -> b."""
    return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def _segments_cross(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether segment p-q properly crosses or touches each segment a[i]-b[i] (arrays (M, 2)).

    Segments sharing an endpoint with p-q are the caller's to exclude.
    """
    eps = 1e-12
    d1 = _cross2(q - p, a - p)
    d2 = _cross2(q - p, b - p)
    d3 = _cross2(b - a, p - a)
    d4 = _cross2(b - a, q - a)
    proper = (d1 * d2 < -eps) & (d3 * d4 < -eps)

    # collinear overlaps count as touching: a bridge running along an edge is not allowed
    def on_seg(s0, s1, r, d):
        within = (np.minimum(s0[..., 0], s1[..., 0]) - 1e-12 <= r[..., 0]) & (
            r[..., 0] <= np.maximum(s0[..., 0], s1[..., 0]) + 1e-12
        )
        within &= (np.minimum(s0[..., 1], s1[..., 1]) - 1e-12 <= r[..., 1]) & (
            r[..., 1] <= np.maximum(s0[..., 1], s1[..., 1]) + 1e-12
        )
        return (np.abs(d) <= eps) & within

    touch = on_seg(p, q, a, d1) | on_seg(p, q, b, d2) | on_seg(a, b, p, d3) | on_seg(a, b, q, d4)
    return proper | touch


def _in_cone(pts: np.ndarray, ring: list[int], k: int, target: np.ndarray) -> bool:
    """Whether the direction from ring vertex ``k`` towards ``target`` enters the material wedge.

    The material lies left of every directed ring edge (counter-clockwise outer boundary, clockwise
    holes), so this is O'Rourke's InCone test.
    """
    a = pts[ring[k]]
    a0 = pts[ring[k - 1]]
    a1 = pts[ring[(k + 1) % len(ring)]]
    if _orient(a, a1, a0) >= 0:  # convex vertex
        return _orient(a, target, a0) > 0 and _orient(target, a, a1) > 0
    return not (_orient(a, target, a1) >= 0 and _orient(target, a, a0) >= 0)


def _bridge_holes(pts: np.ndarray, outer: list[int], holes: list[list[int]]) -> list[int]:
    """Splice each hole into the outer ring through a bridge edge, giving one weakly simple ring.

    Holes are taken right-most first (by their right-most vertex M); each is joined to the nearest
    ring vertex V such that M-V enters the material at both ends and crosses no edge of the ring or
    of a hole not yet spliced. The ring then runs ... V, M, (hole), M, V ... so ear clipping can
    triangulate a polygon with holes.
    """
    ring = list(outer)
    pending = sorted(holes, key=lambda h: -float(np.max(pts[h, 0])))
    for i, hole in enumerate(pending):
        m_local = max(range(len(hole)), key=lambda j: (pts[hole[j], 0], -pts[hole[j], 1]))
        m = hole[m_local]
        pm = pts[m]
        others = list(pending[i + 1 :])
        edge_a = [pts[ring], *[pts[h] for h in others], pts[hole]]
        edge_b = [pts[np.roll(ring, -1)], *[pts[np.roll(h, -1)] for h in others], pts[np.roll(hole, -1)]]
        idx_a = np.concatenate([np.asarray(ring), *[np.asarray(h) for h in others], np.asarray(hole)])
        idx_b = np.concatenate(
            [np.roll(ring, -1), *[np.roll(h, -1) for h in others], np.roll(np.asarray(hole), -1)]
        )
        ea, eb = np.concatenate(edge_a), np.concatenate(edge_b)
        order = np.argsort(np.linalg.norm(pts[ring] - pm, axis=1), kind="stable")
        hole_ring = hole[m_local:] + hole[:m_local]
        chosen = None
        for k in order:
            v = ring[k]
            pv = pts[v]
            if np.allclose(pv, pm):
                continue
            if not _in_cone(pts, ring, int(k), pm):
                continue
            if not _in_cone(pts, hole_ring, 0, pv):
                continue
            share = (idx_a == v) | (idx_b == v) | (idx_a == m) | (idx_b == m)
            hits = _segments_cross(pm, pv, ea, eb) & ~share
            if not hits.any():
                chosen = int(k)
                break
        if chosen is None:
            raise RuntimeError("polygon triangulation: no bridge found from a hole to the outer boundary")
        ring = ring[: chosen + 1] + hole_ring + [m] + ring[chosen:]
    return ring


def _triangulate(outer: np.ndarray, holes: Sequence[np.ndarray] = ()) -> np.ndarray:
    """Ear-clipping triangulation of a simple polygon with simple, disjoint holes.

    Args:
        outer: (N, 2) outer boundary (any orientation; made counter-clockwise).
        holes: (M_k, 2) hole boundaries strictly inside ``outer`` (made clockwise).

    Returns:
        (N + sum M_k - 2 + 2 * len(holes), 3) int triangles, counter-clockwise, indexing the points
        ``concatenate([outer, *holes])`` in the order given (orientation fixes do not reorder the
        caller's indices).
    """
    loops = [np.asarray(outer, dtype=np.float64), *[np.asarray(h, dtype=np.float64) for h in holes]]
    pts = np.concatenate(loops)
    offsets = np.cumsum([0] + [len(lp) for lp in loops])
    idx = [list(range(offsets[i], offsets[i + 1])) for i in range(len(loops))]
    if _signed_area(loops[0]) < 0:
        idx[0] = idx[0][::-1]
    for i in range(1, len(loops)):
        if _signed_area(loops[i]) > 0:
            idx[i] = idx[i][::-1]
    ring = _bridge_holes(pts, idx[0], idx[1:]) if len(loops) > 1 else idx[0]

    tris: list[tuple[int, int, int]] = []
    ring = list(ring)
    guard = 0
    while len(ring) > 3:
        n = len(ring)
        found = False
        for k in range(n):
            a, b, c = ring[k - 1], ring[k], ring[(k + 1) % n]
            pa, pb, pc = pts[a], pts[b], pts[c]
            if _orient(pa, pb, pc) <= 1e-14:
                continue
            # an ear holds no other ring vertex (inside or on its boundary); copies of its own corners
            # (bridge duplicates) do not block it
            others = np.asarray([v for v in ring if v not in (a, b, c)], dtype=np.int64)
            if len(others):
                q = pts[others]
                same = (
                    np.all(np.isclose(q, pa), axis=1)
                    | np.all(np.isclose(q, pb), axis=1)
                    | np.all(np.isclose(q, pc), axis=1)
                )
                q = q[~same]
                d1 = _cross2(pb - pa, q - pa)
                d2 = _cross2(pc - pb, q - pb)
                d3 = _cross2(pa - pc, q - pc)
                if np.any((d1 >= -1e-12) & (d2 >= -1e-12) & (d3 >= -1e-12)):
                    continue
            tris.append((a, b, c))
            del ring[k]
            found = True
            break
        if not found:
            raise RuntimeError(f"polygon triangulation: no ear found with {n} vertices left")
        guard += 1
        if guard > 100000:
            raise RuntimeError("polygon triangulation did not terminate")
    tris.append((ring[0], ring[1], ring[2]))
    return np.asarray(tris, dtype=np.int64)


# --------------------------------------------------------------------------------------------------
# Tiered prisms


@dataclass(frozen=True)
class _Region:
    """A polygon raised to ``height``; children are strictly inside it and disjoint.

    A child of height 0 is a through hole (and has no children); a child lower than its parent is a
    pocket, one higher is a boss.
    """

    loop: np.ndarray  # (N, 2) cm
    height: float  # cm
    children: tuple[_Region, ...] = ()


def _tiered_prism(root: _Region) -> trimesh.Trimesh:
    """Closed triangle mesh of a tree of nested raised polygons (in the generators' units).

    The solid is the set of (x, y, z) with 0 <= z <= h(x, y), h being the height of the innermost
    region holding (x, y). Every region contributes a vertical wall between its parent's height and
    its own and a horizontal cap at its own height (with its children as holes); the root's bottom
    cap at z = 0 has the through holes as holes. Vertices on a loop are shared by the cap and the
    wall meeting there, so the surface is watertight by construction.
    """
    verts: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    count = [0]

    def add_loop(loop: np.ndarray, z: float) -> np.ndarray:
        v = np.column_stack([loop, np.full(len(loop), z)])
        verts.append(v)
        ids = np.arange(count[0], count[0] + len(loop))
        count[0] += len(loop)
        return ids

    def add_wall(lower: np.ndarray, upper: np.ndarray, solid_inside: bool) -> None:
        # loops are counter-clockwise; (b_i, b_i+1, t_i+1) then has the outward normal t x z
        nxt = np.roll(np.arange(len(lower)), -1)
        t1 = np.stack([lower, lower[nxt], upper[nxt]], axis=1)
        t2 = np.stack([lower, upper[nxt], upper], axis=1)
        tri = np.concatenate([t1, t2])
        faces.append(tri if solid_inside else tri[:, ::-1])

    def add_cap(outer_ids: np.ndarray, hole_ids: list[np.ndarray], up: bool) -> None:
        all_ids = np.concatenate([outer_ids, *hole_ids])
        pts = np.concatenate(verts)[all_ids, :2]
        sizes = [len(outer_ids)] + [len(h) for h in hole_ids]
        splits = np.split(pts, np.cumsum(sizes)[:-1])
        tri = all_ids[_triangulate(splits[0], splits[1:])]
        faces.append(tri if up else tri[:, ::-1])

    through_holes: list[np.ndarray] = []

    def build(region: _Region, parent_h: float, attach: np.ndarray | None) -> np.ndarray:
        loop = _ccw(region.loop)
        if region.height < 0 or region.height == parent_h:
            raise ValueError("a region's height must be >= 0 and differ from its parent's")
        if region.height == 0 and region.children:
            raise ValueError("a through hole cannot hold regions")
        if attach is None:
            attach = add_loop(loop, parent_h)
        own = add_loop(loop, region.height)
        if region.height > parent_h:
            add_wall(attach, own, solid_inside=True)
        else:
            add_wall(own, attach, solid_inside=False)
        if region.height == 0:
            through_holes.append(own)
            return attach
        child_attach = [add_loop(_ccw(c.loop), region.height) for c in region.children]
        add_cap(own, child_attach, up=True)
        for c, ca in zip(region.children, child_attach, strict=True):
            build(c, region.height, ca)
        return attach

    if root.height <= 0:
        raise ValueError("the root region needs a positive height")
    base = build(root, 0.0, None)
    add_cap(base, through_holes, up=False)
    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=True)
    return mesh


# --------------------------------------------------------------------------------------------------
# The 20 generators (centimetres). Segment counts put about 1 cm between vertices on curves.


def _poly(points: Sequence[tuple[float, float]]) -> np.ndarray:
    return np.asarray(points, dtype=np.float64)


def _l_block() -> trimesh.Trimesh:
    loop = _poly([(-5, -5), (5, -5), (5, -1), (-1, -1), (-1, 5), (-5, 5)])
    return _tiered_prism(_Region(loop, 6.0))


def _u_channel() -> trimesh.Trimesh:
    loop = _poly([(-7, -5.5), (7, -5.5), (7, 5.5), (3.5, 5.5), (3.5, -2), (-3.5, -2), (-3.5, 5.5), (-7, 5.5)])
    return _tiered_prism(_Region(loop, 5.0))


def _t_block() -> trimesh.Trimesh:
    loop = _poly([(-2, -6), (2, -6), (2, 2), (7, 2), (7, 6), (-7, 6), (-7, 2), (-2, 2)])
    return _tiered_prism(_Region(loop, 7.0))


def _cross_points(half_span: float, half_width: float) -> np.ndarray:
    s, w = half_span, half_width
    corners = [(-w, -s), (w, -s), (w, -w), (s, -w), (s, w), (w, w), (w, s), (-w, s), (-w, w), (-s, w)]
    return _poly([*corners, (-s, -w), (-w, -w)])


def _cross() -> trimesh.Trimesh:
    return _tiered_prism(_Region(_cross_points(7.0, 2.0), 6.0))


def _e_shape() -> trimesh.Trimesh:
    loop = _poly(
        [(-6, -7), (6, -7), (6, -4.2), (-2.8, -4.2), (-2.8, -1.4), (6, -1.4), (6, 1.4), (-2.8, 1.4)]
        + [(-2.8, 4.2), (6, 4.2), (6, 7), (-6, 7)]
    )
    return _tiered_prism(_Region(loop, 4.0))


def _h_beam() -> trimesh.Trimesh:
    loop = _poly(
        [(-6.5, -6), (-3.5, -6), (-3.5, -1.5), (3.5, -1.5), (3.5, -6), (6.5, -6), (6.5, 6), (3.5, 6)]
        + [(3.5, 1.5), (-3.5, 1.5), (-3.5, 6), (-6.5, 6)]
    )
    return _tiered_prism(_Region(loop, 10.0))


def _s_shape() -> trimesh.Trimesh:
    loop = _poly([(-6, 5), (-6, 1), (-2, 1), (-2, -5), (6, -5), (6, -1), (2, -1), (2, 5)])
    return _tiered_prism(_Region(loop, 5.0))


def _y_shape() -> trimesh.Trimesh:
    arm, half_w = 7.0, 1.75
    pts = []
    for k in range(3):
        phi = np.pi / 2 + k * 2 * np.pi / 3
        u = np.array([np.cos(phi), np.sin(phi)])
        n = np.array([-u[1], u[0]])
        pts += [arm * u - half_w * n, arm * u + half_w * n]
        # inner corner between this arm's left edge and the next arm's right edge
        mid = phi + np.pi / 3
        pts.append(half_w / np.sin(np.pi / 3) * np.array([np.cos(mid), np.sin(mid)]))
    return _tiered_prism(_Region(_poly(pts), 7.0))


def _chevron() -> trimesh.Trimesh:
    loop = _poly([(0, -5), (7, 2), (4.9, 4.1), (0, -0.8), (-4.9, 4.1), (-7, 2)])
    return _tiered_prism(_Region(loop, 4.5))


def _star5() -> trimesh.Trimesh:
    k = np.arange(10)
    r = np.where(k % 2 == 0, 7.5, 3.0)
    t = np.pi / 2 + k * np.pi / 5
    return _tiered_prism(_Region(np.stack([r * np.cos(t), r * np.sin(t)], axis=1), 5.0))


def _cog() -> trimesh.Trimesh:
    teeth, r_root, r_tip = 6, 4.0, 7.0
    pts = []
    pitch = 2 * np.pi / teeth
    for k in range(teeth):
        c = k * pitch
        # a tooth is a trapezoid: wider at the root (0.42 pitch) than at the tip (0.3 pitch)
        pts += list(_arc((0, 0), r_root, c - 0.5 * pitch, c - 0.21 * pitch, 3))
        pts += list(_arc((0, 0), r_tip, c - 0.15 * pitch, c + 0.15 * pitch, 3))
        pts += list(_arc((0, 0), r_root, c + 0.21 * pitch, c + 0.5 * pitch, 3)[:-1])
    pts = np.asarray(pts)
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9
    return _tiered_prism(_Region(pts[keep], 4.0))


def _c_ring() -> trimesh.Trimesh:
    r_out, r_in, gap = 6.5, 4.0, np.deg2rad(80)
    a0, a1 = gap / 2, 2 * np.pi - gap / 2
    loop = np.concatenate([_arc((0, 0), r_out, a0, a1, 40), _arc((0, 0), r_in, a1, a0, 26)])
    return _tiered_prism(_Region(loop, 6.0))


def _ring() -> trimesh.Trimesh:
    return _tiered_prism(_Region(_circle(7.0, 48), 4.0, (_Region(_circle(4.5, 32), 0.0),)))


def _crescent() -> trimesh.Trimesh:
    big, small, d = 7.0, 5.5, 3.5  # disc(big) minus disc(small, centred at (d, 0))
    x = (big**2 - small**2 + d**2) / (2 * d)
    y = np.sqrt(big**2 - x**2)
    alpha = np.arctan2(y, x)
    beta = np.arctan2(y, x - d)
    outer = _arc((0, 0), big, alpha, 2 * np.pi - alpha, 40)
    inner = _arc((d, 0), small, 2 * np.pi - beta, beta, 30)[1:-1]
    return _tiered_prism(_Region(np.concatenate([outer, inner]), 5.0))


def _horseshoe() -> trimesh.Trimesh:
    r_out, r_in, leg = 6.0, 3.5, 5.0
    loop = np.concatenate(
        [
            _poly([(r_out, -leg)]),
            _arc((0, 0), r_out, 0, np.pi, 24),
            _poly([(-r_out, -leg), (-r_in, -leg)]),
            _arc((0, 0), r_in, np.pi, 0, 14),
            _poly([(r_in, -leg)]),
        ]
    )
    return _tiered_prism(_Region(loop, 4.5))


def _mug() -> trimesh.Trimesh:
    # A filled mug: CoACD cuts only along axis-aligned planes, so a thin round wall would need far
    # more than 12 parts to keep the inside of the cup free; the handle's loop is the concavity.
    r, y_h = 4.0, 2.5  # cup radius, half-width of the handle's root
    theta = np.arcsin(y_h / r)
    cx = r + 2.0  # centre of the handle's round end
    # around the cup from the handle's top root to its bottom root, then round the handle's end
    outer = np.concatenate(
        [_arc((0, 0), r, theta, 2 * np.pi - theta, 44), _arc((cx, 0), y_h, -np.pi / 2, np.pi / 2, 12)]
    )
    hole_r = 1.7  # a 3.4 cm x 3.4 cm opening: a finger fits through with room to spare
    handle_hole = np.concatenate(
        [
            _poly([(r + 0.3, -hole_r)]),
            _arc((cx, 0), hole_r, -np.pi / 2, np.pi / 2, 9),
            _poly([(r + 0.3, hole_r)]),
        ]
    )
    return _tiered_prism(_Region(outer, 9.0, (_Region(handle_hole, 0.0),)))


def _arrow() -> trimesh.Trimesh:
    loop = _poly([(-6.5, -1.25), (1.5, -1.25), (1.5, -4.5), (6.5, 0), (1.5, 4.5), (1.5, 1.25), (-6.5, 1.25)])
    return _tiered_prism(_Region(loop, 5.0))


def _tray() -> trimesh.Trimesh:
    inner = _Region(_rect(-6, -6, 6, 6), 1.0)
    return _tiered_prism(_Region(_rect(-7, -7, 7, 7), 4.0, (inner,)))


def _stepped_cross() -> trimesh.Trimesh:
    boss = _Region(_rect(-1.5, -1.5, 1.5, 1.5), 12.0)
    return _tiered_prism(_Region(_cross_points(7.0, 2.5), 4.0, (boss,)))


def _bone() -> trimesh.Trimesh:
    r, cx, half_bar = 3.2, 4.8, 1.0
    a = np.arcsin(half_bar / r)
    right = _arc((cx, 0), r, np.pi + a, 3 * np.pi - a, 28)
    left = _arc((-cx, 0), r, a, 2 * np.pi - a, 28)
    return _tiered_prism(_Region(np.concatenate([right, left]), 4.0))


_GENERATORS: dict[str, Callable[[], trimesh.Trimesh]] = {
    "l_block": _l_block,
    "u_channel": _u_channel,
    "t_block": _t_block,
    "cross": _cross,
    "e_shape": _e_shape,
    "h_beam": _h_beam,
    "s_shape": _s_shape,
    "y_shape": _y_shape,
    "chevron": _chevron,
    "star5": _star5,
    "cog": _cog,
    "c_ring": _c_ring,
    "ring": _ring,
    "crescent": _crescent,
    "horseshoe": _horseshoe,
    "mug": _mug,
    "arrow": _arrow,
    "tray": _tray,
    "stepped_cross": _stepped_cross,
    "bone": _bone,
}

MESH_NAMES: tuple[str, ...] = tuple(_GENERATORS)


def _normalise(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Translate so the footprint box is centred on the origin and the lowest point is at z = 0."""
    lo, hi = mesh.bounds
    shift = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    return trimesh.Trimesh(mesh.vertices + shift, mesh.faces.copy(), process=False)


def _check_name(name: str) -> None:
    if name not in _GENERATORS:
        raise KeyError(f"unknown mesh {name!r}; expected one of {', '.join(MESH_NAMES)}")


def generate_mesh(name: str) -> trimesh.Trimesh:
    """Build mesh ``name`` from its generator, in metres, in the asset frame (no decomposition)."""
    _check_name(name)
    raw = _GENERATORS[name]()
    mesh = trimesh.Trimesh(np.asarray(raw.vertices, dtype=np.float64) * 0.01, raw.faces, process=False)
    mesh = _normalise(mesh)
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise RuntimeError(f"generator for {name!r} made a mesh that is not a closed, outward-facing surface")
    return mesh


def mesh_hash(mesh: trimesh.Trimesh) -> str:
    """SHA-256 of a mesh's faces and of its vertices quantised to 0.1 um.

    Quantising keeps the hash stable across platforms whose libm differ in the last bit of sin/cos.
    """
    h = hashlib.sha256()
    h.update(np.round(np.asarray(mesh.vertices, dtype=np.float64) * 1e7).astype("<i8").tobytes())
    h.update(np.asarray(mesh.faces, dtype="<i8").tobytes())
    return h.hexdigest()


# --------------------------------------------------------------------------------------------------
# Decomposition


def _as_trimesh(mesh: trimesh.Trimesh, what: str) -> trimesh.Trimesh:
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"{what}: expected a trimesh.Trimesh, got {type(mesh).__name__}")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise ValueError(f"{what}: expected at least 4 vertices of shape (N, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
        raise ValueError(f"{what}: expected at least 4 triangles of shape (F, 3), got {f.shape}")
    if not np.isfinite(v).all():
        raise ValueError(f"{what}: vertices must be finite, found NaN or inf")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"{what}: face indices must lie in 0..{len(v) - 1}")
    return mesh


def decompose(
    mesh: trimesh.Trimesh,
    *,
    threshold: float = DEFAULT_THRESHOLD,
    max_parts: int = DEFAULT_MAX_PARTS,
    seed: int = 0,
    resolution: int = DEFAULT_RESOLUTION,
    preprocess_resolution: int = DEFAULT_PREPROCESS_RESOLUTION,
) -> list[trimesh.Trimesh]:
    """Approximate convex decomposition of ``mesh`` with CoACD: mesh ~= union_k hull(P_k).

    CoACD cuts the mesh until every piece's concavity (its collision-aware distance to its own
    convex hull, on CoACD's normalised mesh) is below ``threshold``, then merges pieces down to at
    most ``max_parts``. Each returned part is the convex hull of a piece's vertices, outward-facing
    and closed, in the input's frame and units.

    Deterministic: CoACD's random tree search is seeded with ``seed``; same input and settings give
    the same parts.

    Args:
        mesh: a triangle mesh, ideally closed (CoACD repairs a non-manifold input first).
        threshold: concavity bound in (0, 1]; smaller gives more, tighter parts.
        max_parts: upper bound on the number of parts (>= 1).
        seed: CoACD's random seed.
        resolution: CoACD's sampling resolution for the concavity measure.
        preprocess_resolution: voxel resolution of CoACD's manifold repair (used only when needed).

    Returns:
        1 .. max_parts convex trimesh.Trimesh parts.
    """
    mesh = _as_trimesh(mesh, "decompose(mesh)")
    if not (isinstance(threshold, (int, float)) and 0 < threshold <= 1):
        raise ValueError(f"decompose: threshold must be a number in (0, 1], got {threshold!r}")
    if not (isinstance(max_parts, (int, np.integer)) and max_parts >= 1):
        raise ValueError(f"decompose: max_parts must be an integer >= 1, got {max_parts!r}")
    import coacd  # imported here so loading shipped assets never needs it

    coacd.set_log_level("error")
    cm = coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32))
    pieces = coacd.run_coacd(
        cm,
        threshold=float(threshold),
        max_convex_hull=int(max_parts),
        preprocess_mode="auto",
        preprocess_resolution=int(preprocess_resolution),
        resolution=int(resolution),
        merge=True,
        seed=int(seed),
    )
    parts = []
    min_volume = 1e-12 * mesh.convex_hull.volume
    for verts, _faces in pieces:
        verts = np.asarray(verts, dtype=np.float64)
        if len(verts) < 4:
            continue
        hull = trimesh.convex.convex_hull(verts)
        # a sliver with no volume cannot be a MuJoCo mesh (its inertia is undefined); skip it
        if hull.volume > min_volume:
            parts.append(hull)
    if not parts:
        raise RuntimeError("decompose: CoACD returned no part with positive volume")
    return parts


# --------------------------------------------------------------------------------------------------
# Asset files


def _pack(name: str, mesh: trimesh.Trimesh, parts: list[trimesh.Trimesh], settings: dict) -> dict:
    return {
        "format": np.array(ASSET_FORMAT, dtype=np.int64),
        "generator_version": np.array(GENERATOR_VERSION),
        "name": np.array(name),
        "mesh_hash": np.array(mesh_hash(mesh)),
        "settings": np.array(repr(sorted(settings.items()))),
        "vertices": np.asarray(mesh.vertices, dtype=np.float64),
        "faces": np.asarray(mesh.faces, dtype=np.int32),
        "part_vertices": np.concatenate([p.vertices for p in parts]).astype(np.float64),
        "part_faces": np.concatenate([p.faces for p in parts]).astype(np.int32),
        "part_vertex_counts": np.array([len(p.vertices) for p in parts], dtype=np.int64),
        "part_face_counts": np.array([len(p.faces) for p in parts], dtype=np.int64),
    }


def _save_npz(path: Path, arrays: dict) -> None:
    """Write atomically, so an interrupted rebuild never leaves a truncated asset."""
    atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))


def read_asset_file(path: str | Path) -> tuple[MeshAsset, dict[str, str]]:
    """Load an asset ``.npz`` (no pickles) and return it with its metadata strings."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(f"mesh asset {path}: cannot read it as an .npz file ({err})") from err
    needed = {"format", "generator_version", "name", "mesh_hash", "vertices", "faces"}
    needed |= {"part_vertices", "part_faces", "part_vertex_counts", "part_face_counts"}
    missing = needed - set(data)
    if missing:
        raise ValueError(f"mesh asset {path}: missing arrays {sorted(missing)}")
    if int(data["format"]) != ASSET_FORMAT:
        raise ValueError(f"mesh asset {path}: format {int(data['format'])}, expected {ASSET_FORMAT}")
    mesh = trimesh.Trimesh(data["vertices"].astype(np.float64), data["faces"].astype(np.int64), process=False)
    vc, fc = data["part_vertex_counts"], data["part_face_counts"]
    if len(vc) != len(fc) or vc.sum() != len(data["part_vertices"]) or fc.sum() != len(data["part_faces"]):
        raise ValueError(f"mesh asset {path}: part counts do not match the part arrays")
    pv = np.split(data["part_vertices"].astype(np.float64), np.cumsum(vc)[:-1])
    pf = np.split(data["part_faces"].astype(np.int64), np.cumsum(fc)[:-1])
    parts = [trimesh.Trimesh(v, f, process=False) for v, f in zip(pv, pf, strict=True)]
    meta = {k: str(data[k]) for k in ("generator_version", "name", "mesh_hash")}
    meta["settings"] = str(data.get("settings", ""))
    return MeshAsset(name=meta["name"], mesh=mesh, parts=parts), meta


def _default_settings() -> dict:
    return {
        "threshold": DEFAULT_THRESHOLD,
        "max_parts": DEFAULT_MAX_PARTS,
        "seed": 0,
        "resolution": DEFAULT_RESOLUTION,
        "preprocess_resolution": DEFAULT_PREPROCESS_RESOLUTION,
    }


# Shapes whose optimal decomposition is much smaller than CoACD's at the default cap: the tray is a
# floor and four walls, and CoACD at 12 parts cuts the walls into pieces that add geoms for nothing.
_MAX_PARTS_OVERRIDE = {"tray": 6}


def _settings_for(name: str) -> dict:
    return {**_default_settings(), "max_parts": _MAX_PARTS_OVERRIDE.get(name, DEFAULT_MAX_PARTS)}


def asset_path(name: str) -> Path:
    _check_name(name)
    return ASSET_DIR / f"{name}.npz"


def load_asset(path: str | Path, name: str | None = None) -> MeshAsset:
    """Load an asset file and check that this code's generator made it (and that it holds ``name``).

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: unreadable, incomplete, made by another ``GENERATOR_VERSION``, or holding
            another mesh; ``python -m analysis.build_meshes --rebuild`` regenerates the shipped set.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"mesh asset {path} is missing; run `python -m analysis.build_meshes --rebuild`"
        )
    asset, meta = read_asset_file(path)
    if meta["generator_version"] != GENERATOR_VERSION:
        raise ValueError(
            f"mesh asset {path} was made by generator {meta['generator_version']!r}, this code is "
            f"{GENERATOR_VERSION!r}; run `python -m analysis.build_meshes --rebuild`"
        )
    if name is not None and meta["name"] != name:
        raise ValueError(f"mesh asset {path} holds mesh {meta['name']!r}, expected {name!r}")
    return asset


@functools.cache
def load_mesh(name: str) -> MeshAsset:
    """The shipped mesh ``name`` with its convex parts (cached; never runs CoACD).

    Raises:
        KeyError: ``name`` is not in ``MESH_NAMES``.
        FileNotFoundError / ValueError: as :func:`load_asset`.
    """
    return load_asset(asset_path(name), name)


def mesh_library() -> list[MeshAsset]:
    """All 20 shipped meshes, in ``MESH_NAMES`` order."""
    return [load_mesh(n) for n in MESH_NAMES]


def stale_assets(names: Sequence[str] | None = None) -> list[str]:
    """The shipped meshes (default all, in ``MESH_NAMES`` order) whose asset file is missing, unreadable,
    or not what the generator makes today (another ``GENERATOR_VERSION`` or mesh hash)."""
    names = list(MESH_NAMES if names is None else names)
    for n in names:
        _check_name(n)
    stale = []
    for n in names:
        try:
            _, meta = read_asset_file(asset_path(n))
            ok = meta["generator_version"] == GENERATOR_VERSION and meta["mesh_hash"] == mesh_hash(
                generate_mesh(n)
            )
        except (OSError, ValueError, KeyError):
            ok = False
        if not ok:
            stale.append(n)
    return stale


def build_asset(name: str, **settings) -> MeshAsset:
    """Generate mesh ``name`` and decompose it with its shipped settings, updated by ``settings``.

    Runs CoACD (seconds); :func:`load_mesh` gives the shipped result without it.
    """
    mesh = generate_mesh(name)
    return MeshAsset(name=name, mesh=mesh, parts=decompose(mesh, **{**_settings_for(name), **settings}))


def rebuild(
    names: Sequence[str] | None = None, out_dir: str | Path = ASSET_DIR, verbose: bool = True
) -> dict:
    """Regenerate and decompose the shipped meshes, writing ``out_dir/<name>.npz``.

    Returns:
        {name: {"parts": int, "seconds": float, "hull_volume_ratio": float}}
    """
    names = list(MESH_NAMES if names is None else names)
    for n in names:
        _check_name(n)
    report = {}
    t_all = time.perf_counter()
    for i, n in enumerate(names):
        t0 = time.perf_counter()
        settings = _settings_for(n)
        asset = build_asset(n, **settings)
        dt = time.perf_counter() - t0
        _save_npz(Path(out_dir) / f"{n}.npz", _pack(n, asset.mesh, asset.parts, settings))
        report[n] = {"parts": len(asset.parts), "seconds": dt, "hull_volume_ratio": asset.hull_volume_ratio}
        if verbose:
            print(
                f"[{i + 1:2d}/{len(names)}] {n:14s} {len(asset.parts):2d} parts  "
                f"vol/hull {asset.hull_volume_ratio:.3f}  coacd {dt:6.1f} s",
                flush=True,
            )
    if verbose:
        print(f"done: {len(names)} meshes in {time.perf_counter() - t_all:.1f} s -> {out_dir}", flush=True)
    load_mesh.cache_clear()
    return report


# --------------------------------------------------------------------------------------------------
# User meshes


CACHE_ENV = "TACTILE_BAYES_CACHE"


class CacheDirError(OSError, UserError):
    """The cache directory for user mesh decompositions cannot be created or written."""


def cache_dir() -> Path:
    """``$TACTILE_BAYES_CACHE`` if set, else ``~/.cache/tactile_bayes``; user decompositions go here."""
    env = os.environ.get(CACHE_ENV)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "tactile_bayes"


def _writable_cache(folder: Path, from_argument: bool) -> None:
    """Fail before a decomposition of a minute, not after it, when its result could not be kept."""
    how = (
        "pass another cache= directory"
        if from_argument
        else f"set the environment variable {CACHE_ENV} to a writable directory"
    )
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise CacheDirError(
            f"cannot write the mesh decomposition cache {folder} ({err.strerror or err}); {how}"
        ) from err


def clear_cache(cache: str | os.PathLike | None = None) -> list[Path]:
    """Delete every cached user mesh decomposition under ``cache`` (default :func:`cache_dir`); returns them."""
    folder = (Path(cache) if cache is not None else cache_dir()) / "meshes"
    removed = sorted(folder.glob("user_*.npz")) if folder.is_dir() else []
    for p in removed:
        p.unlink()
    return removed


class _Progress:
    """A tqdm line with the elapsed time while CoACD runs (one call with no progress of its own)."""

    def __init__(self, desc: str, enabled: bool):
        self.desc, self.enabled = desc, enabled

    def __enter__(self):
        if not self.enabled:
            return self
        import threading

        from tqdm import tqdm

        self.bar = tqdm(total=1, desc=self.desc, bar_format="{desc}: {elapsed}", file=sys.stderr)
        self.stop = threading.Event()

        def tick():
            while not self.stop.wait(1.0):
                self.bar.refresh()

        self.thread = threading.Thread(target=tick, daemon=True)
        self.thread.start()
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self.stop.set()
            self.thread.join()
            self.bar.update(1)
            self.bar.close()
        return False


def user_mesh_asset(
    source: str | os.PathLike | trimesh.Trimesh,
    *,
    name: str | None = None,
    threshold: float = DEFAULT_THRESHOLD,
    max_parts: int = DEFAULT_MAX_PARTS,
    seed: int = 0,
    cache: str | os.PathLike | None = None,
    progress: bool = True,
) -> MeshAsset:
    """A user's mesh (file path or trimesh.Trimesh, in metres) as a decomposed MeshAsset.

    The mesh is moved into the asset frame (footprint box centred on the origin, lowest point at
    z = 0). Its decomposition is cached under ``cache`` (default :func:`cache_dir`, i.e.
    ``$TACTILE_BAYES_CACHE``) as ``meshes/user_<hash>.npz``, the hash of the normalised mesh and the
    decomposition settings, so a mesh is decomposed once per machine; :func:`clear_cache` empties it.
    ``progress`` shows a line with the elapsed time on stderr while a decomposition runs.

    Raises:
        FileNotFoundError: no file at ``source`` (the message lists the shipped mesh names).
        CacheDirError: the cache directory cannot be written (before any decomposition is started).
    """
    if isinstance(source, trimesh.Trimesh):
        raw = source
        label = name or "user_mesh"
    elif isinstance(source, (str, os.PathLike)):
        p = Path(source)
        if not p.is_file():
            raise FileNotFoundError(
                f"user mesh: no file at {p}, and {str(source)!r} is not a shipped mesh; shipped meshes: "
                f"{', '.join(MESH_NAMES)}"
            )
        try:
            raw = trimesh.load(p, force="mesh")
        except Exception as err:  # trimesh raises many types for unreadable files
            raise ValueError(f"user mesh {p}: trimesh cannot read it ({err})") from err
        label = name or p.stem
    else:
        raise TypeError(f"user mesh: expected a path or a trimesh.Trimesh, got {type(source).__name__}")
    _as_trimesh(raw, f"user mesh {label!r}")
    mesh = _normalise(trimesh.Trimesh(np.asarray(raw.vertices, dtype=np.float64), raw.faces, process=True))
    extents = np.ptp(mesh.vertices, axis=0)
    if extents.min() <= 1e-6 * extents.max():
        raise ValueError(f"user mesh {label!r}: it is flat (extents {extents.tolist()} m); expected a solid")
    settings = {**_default_settings(), "threshold": threshold, "max_parts": max_parts, "seed": seed}
    h = hashlib.sha256()
    h.update(mesh_hash(mesh).encode())
    h.update(repr(sorted(settings.items())).encode())
    h.update(GENERATOR_VERSION.encode())
    path = Path(cache) if cache is not None else cache_dir()
    path = path / "meshes" / f"user_{h.hexdigest()[:32]}.npz"
    if path.exists():
        try:
            asset = load_asset(path)
            return MeshAsset(name=label, mesh=asset.mesh, parts=asset.parts)
        except ValueError:
            pass  # a damaged cache entry is rebuilt below
    _writable_cache(path.parent, cache is not None)
    with _Progress(f"decomposing mesh {label!r} into convex parts (once; cached in {path.parent})", progress):
        parts = decompose(mesh, threshold=threshold, max_parts=max_parts, seed=seed)
    _save_npz(path, _pack(label, mesh, parts, settings))
    return MeshAsset(name=label, mesh=mesh, parts=parts)


# --------------------------------------------------------------------------------------------------
# Geometry queries


def winding_number(mesh: trimesh.Trimesh, points: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Generalised winding number w(p) = (1 / 4 pi) sum_f Omega_f(p) of points w.r.t. a mesh.

    Omega_f is the signed solid angle of triangle f seen from p (Van Oosterom and Strackee):
    tan(Omega / 2) = a . (b x c) / (|a||b||c| + (a.b)|c| + (a.c)|b| + (b.c)|a|), with a, b, c the
    triangle's corners relative to p. For a closed outward-facing mesh w = 1 inside and 0 outside.

    Args:
        mesh: triangle mesh with F faces.
        points: (N, 3).

    Returns:
        (N,) float64.
    """
    tri = np.asarray(mesh.triangles, dtype=np.float64)  # (F, 3, 3)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(pts))
    # corner coordinates as (1, F) rows; per-component arithmetic on (n, F) blocks avoids the
    # (n, F, 3) temporaries of np.cross / einsum, which dominate the cost otherwise
    cx = [tri[None, :, k, 0] for k in range(3)]
    cy = [tri[None, :, k, 1] for k in range(3)]
    cz = [tri[None, :, k, 2] for k in range(3)]
    for s in range(0, len(pts), chunk):
        px, py, pz = (pts[s : s + chunk, i : i + 1] for i in range(3))
        ax, bx, qx = cx[0] - px, cx[1] - px, cx[2] - px
        ay, by, qy = cy[0] - py, cy[1] - py, cy[2] - py
        az, bz, qz = cz[0] - pz, cz[1] - pz, cz[2] - pz
        la = np.sqrt(ax * ax + ay * ay + az * az)
        lb = np.sqrt(bx * bx + by * by + bz * bz)
        lq = np.sqrt(qx * qx + qy * qy + qz * qz)
        det = ax * (by * qz - bz * qy) + ay * (bz * qx - bx * qz) + az * (bx * qy - by * qx)
        ab = ax * bx + ay * by + az * bz
        aq = ax * qx + ay * qy + az * qz
        bq = bx * qx + by * qy + bz * qz
        den = la * lb * lq + ab * lq + aq * lb + bq * la
        out[s : s + chunk] = np.arctan2(det, den).sum(axis=1) / (2 * np.pi)
    return out


def inside_mesh(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """(N,) bool: points inside a closed mesh (winding number > 1/2)."""
    return winding_number(mesh, points) > 0.5


def inside_convex(part: trimesh.Trimesh, points: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """(N,) bool: points inside a convex, outward-facing mesh: n_f . (p - v_f) <= tol for every face f."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(part.face_normals)
    v0 = np.asarray(part.triangles)[:, 0]
    return np.all(pts @ n.T - np.einsum("fi,fi->f", n, v0)[None] <= tol, axis=1)


def inside_parts(parts: Sequence[trimesh.Trimesh], points: np.ndarray) -> np.ndarray:
    """(N,) bool: points inside the union of convex parts."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    hit = np.zeros(len(pts), dtype=bool)
    for p in parts:
        hit |= inside_convex(p, pts)
    return hit


# --------------------------------------------------------------------------------------------------
# MuJoCo


def add_mesh_to_body(
    spec,
    body,
    asset: MeshAsset,
    *,
    scale: float = 1.0,
    prefix: str,
    rgba: Sequence[float] = (0.7, 0.55, 0.4, 1.0),
) -> list:
    """Add ``asset``'s convex parts to ``body`` as MuJoCo mesh geoms: one spec mesh and one geom per part.

    MuJoCo collides a mesh geom through its convex hull, so giving each convex part its own geom
    makes MuJoCo collide the union of the parts, which keeps the shape's concavities. The parts are
    placed in the body frame exactly as in the asset frame (the geoms keep default pos and quat, and
    MuJoCo compensates the re-centring it applies to mesh vertices), scaled uniformly by ``scale``.

    Mesh names are ``f"{prefix}part{k}"`` and geom names ``f"{prefix}geom{k}"``, so ``prefix`` must be
    unique per object in a spec.

    Args:
        spec: the mujoco.MjSpec that owns the meshes.
        body: the mujoco.MjsBody (of ``spec``) that receives the geoms.
        asset: the mesh and its parts.
        scale: uniform scale factor (> 0).
        prefix: name prefix for the meshes and geoms.
        rgba: geom colour, 4 values in [0, 1].

    Returns:
        The list of added mujoco.MjsGeom, one per part.
    """
    import mujoco

    if not isinstance(spec, mujoco.MjSpec):
        raise TypeError(f"add_mesh_to_body: spec must be a mujoco.MjSpec, got {type(spec).__name__}")
    if not isinstance(asset, MeshAsset):
        raise TypeError(f"add_mesh_to_body: asset must be a MeshAsset, got {type(asset).__name__}")
    if not (isinstance(scale, (int, float, np.floating)) and np.isfinite(scale) and scale > 0):
        raise ValueError(f"add_mesh_to_body: scale must be a finite number > 0, got {scale!r}")
    if not isinstance(prefix, str) or not prefix:
        raise ValueError(f"add_mesh_to_body: prefix must be a non-empty string, got {prefix!r}")
    rgba_arr = np.asarray(rgba, dtype=np.float64)
    if rgba_arr.shape != (4,) or not np.all((rgba_arr >= 0) & (rgba_arr <= 1)):
        raise ValueError(f"add_mesh_to_body: rgba must be 4 numbers in [0, 1], got {rgba!r}")
    taken = {m.name for m in spec.meshes}
    clash = [f"{prefix}part{k}" for k in range(len(asset.parts)) if f"{prefix}part{k}" in taken]
    if clash:
        raise ValueError(
            f"add_mesh_to_body: mesh name {clash[0]!r} is already in the spec; use another prefix"
        )
    geoms = []
    for k, part in enumerate(asset.parts):
        m = spec.add_mesh()
        m.name = f"{prefix}part{k}"
        m.uservert = np.asarray(part.vertices, dtype=np.float64).ravel() * float(scale)
        m.userface = np.asarray(part.faces, dtype=np.int32).ravel()
        # parts are convex, so the convex-hull inertia is exact and never fails on thin parts the
        # way the legacy volume computation can
        m.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_CONVEX
        g = body.add_geom()
        g.name = f"{prefix}geom{k}"
        g.type = mujoco.mjtGeom.mjGEOM_MESH
        g.meshname = m.name
        g.rgba = rgba_arr
        geoms.append(g)
    return geoms
