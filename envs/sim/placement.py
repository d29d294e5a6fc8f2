"""Re-place the primitive objects of a compiled tabletop model for a new scene, without compiling.

A preset draws a new scene every episode. Compiling a model for it costs more than the rest of the
episode's setup together (MuJoCo's compiler has a fixed cost of its own), yet a scene of a preset has
the same number of objects each time, so every model of the preset has the same sizes and only a few
of its fields depend on the objects. :func:`place_primitives` writes those fields with exactly the
values the compiler gives them (``tests/test_env_speed_placement.py`` compares every field of the
model with a fresh compile of the same scene), so an episode on a re-placed model is the episode on a
freshly compiled one, bit for bit.

It relies on the objects' fixed explicit inertial (:data:`envs.sim.tabletop.STATIC_MASS`): with it,
the object-dependent fields are the body's pose, the geom's type, size, frame and bounds, the body's
bounding-volume node and ``stat.meansize``.
"""

from __future__ import annotations

import itertools
import math

import mujoco
import numpy as np

from ..scene import Primitive, Scene
from . import tabletop as sim

_SAMEFRAME_BODY = int(mujoco.mjtSameFrame.mjSAMEFRAME_BODY)
_SAMEFRAME_NONE = int(mujoco.mjtSameFrame.mjSAMEFRAME_NONE)
_J = mujoco.mjtJoint
_HINGE, _BALL, _FREE = int(_J.mjJNT_HINGE), int(_J.mjJNT_BALL), int(_J.mjJNT_FREE)
_CORNERS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))


def compiled_quat(quat) -> np.ndarray:
    """A quaternion as the compiler stores it (normalised by MuJoCo's own ``mju_normalize4``)."""
    q = np.array(quat, dtype=np.float64)
    mujoco.mju_normalize4(q)
    return q


def primitive_bounds(kind: str, size) -> tuple[np.ndarray, float]:
    """``(half-extents (3,), bounding radius)`` of a primitive in its own frame, as the compiler computes them."""
    s = list(size) + [0.0] * (3 - len(size))
    if kind == "box":
        return np.array(s), math.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    if kind == "sphere":
        return np.array([s[0]] * 3), s[0]
    if kind == "cylinder":
        return np.array([s[0], s[0], s[1]]), math.sqrt(s[0] * s[0] + s[1] * s[1])
    if kind == "capsule":
        return np.array([s[0], s[0], s[1] + s[0]]), s[0] + s[1]
    if kind == "ellipsoid":
        return np.array(s), max(s)
    raise ValueError(f"primitive_bounds: unknown primitive type {kind!r}")


def _rotated_box(half: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """``(6,)`` centre and half-extents of the axis-aligned box around a box ``half`` turned by ``quat``,
    as the compiler builds a body's bounding volume (its corners through ``mju_rotVecQuat``)."""
    pts = np.empty((8, 3))
    for i, c in enumerate(_CORNERS * half):
        mujoco.mju_rotVecQuat(pts[i], c, quat)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return np.concatenate([(hi + lo) / 2, (hi - lo) / 2])


class PrimitivePlacer:
    """Writes a scene of primitives into a compiled model of the same number of objects
    (:func:`envs.sim.tabletop.scene_spec` of any scene of that size); built once per model layout."""

    def __init__(self, model: mujoco.MjModel):
        self.bodies: list[int] = []
        for k in itertools.count():
            b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"object{k}")
            if b < 0:
                break
            if model.body_geomnum[b] != 1 or model.body_bvhnum[b] != 1:
                raise ValueError(f"PrimitivePlacer: object{k} is not a one-geom primitive body")
            self.bodies.append(b)
        self.geoms = [int(model.body_geomadr[b]) for b in self.bodies]
        self.bvh = [int(model.body_bvhadr[b]) for b in self.bodies]
        # the other bodies' sizes in stat.meansize: a rotational dof's length is its body's size, a body
        # with neither dofs nor geoms has the minimum (see MuJoCo's setStat)
        rot = {}
        for d in range(model.nv):
            j = model.dof_jntid[d]
            kind = int(model.jnt_type[j])
            if kind in (_HINGE, _BALL) or (kind == _FREE and d - model.jnt_dofadr[j] >= 3):
                rot.setdefault(int(model.dof_bodyid[d]), float(model.dof_length[d]))
        objects = set(self.bodies)
        self.sizes: list[float | None] = []
        for b in range(1, model.nbody):
            if b in objects:
                self.sizes.append(None)
            elif b in rot:
                self.sizes.append(rot[b])
            elif model.body_geomnum[b] == 0:
                self.sizes.append(1e-5)
            else:
                raise ValueError(f"PrimitivePlacer: body {b} has geoms but no rotational dof")
        self._capsule_quat = compiled_quat(sim.CAPSULE_QUAT)

    def place(self, model: mujoco.MjModel, scene: Scene) -> None:
        """Give ``model`` the objects of ``scene`` (primitives only, as many as the model has)."""
        objs = scene.objects
        if len(objs) != len(self.bodies) or not all(isinstance(o, Primitive) for o in objs):
            raise ValueError(
                f"place: expected a scene of {len(self.bodies)} primitives, got {len(objs)} objects"
            )
        radius: dict[int, float] = {}
        for b, g, node, obj in zip(self.bodies, self.geoms, self.bvh, objs, strict=True):
            model.body_pos[b] = (*obj.position, obj.center_z)
            model.body_quat[b] = compiled_quat(sim.yaw_quat(obj.yaw))
            half, rbound = primitive_bounds(obj.type, obj.size)
            model.geom_type[g] = int(sim.PRIMITIVE_GEOMS[obj.type])
            model.geom_size[g] = list(obj.size) + [0.0] * (3 - len(obj.size))
            model.geom_rbound[g] = rbound
            model.geom_aabb[g] = (0.0, 0.0, 0.0, *half)
            model.geom_rgba[g] = obj.rgba if obj.rgba is not None else sim.DEFAULT_RGBA
            if obj.type == "capsule":
                model.geom_quat[g] = self._capsule_quat
                model.geom_sameframe[g] = _SAMEFRAME_NONE
                model.bvh_aabb[node] = _rotated_box(half, self._capsule_quat)
            else:
                model.geom_quat[g] = (1.0, 0.0, 0.0, 0.0)
                model.geom_sameframe[g] = _SAMEFRAME_BODY
                model.bvh_aabb[node] = model.geom_aabb[g]
            radius[b] = rbound
        n = model.nbody - 1
        mean = 0.0
        for b, size in enumerate(self.sizes, start=1):
            mean += max(radius[b] if size is None else size, 1e-5) / n
        model.stat.meansize = mean
