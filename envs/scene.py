"""Tabletop scenes: what lies on the table, as data, and the presets that are resampled every episode.

A :class:`Scene` is a list of objects resting on the table top (``z = 0``), each a :class:`Primitive`
(box, cylinder, sphere, capsule, ellipsoid) or a :class:`MeshObject` (a user mesh file or
``trimesh.Trimesh``, or one of the 20 shipped meshes by name). Positions are ``(x, y)`` in metres in
the world frame, whose origin is the centre of the camera's view of the table; ``x`` points to the
image's right (EAST, col + 1) and ``y`` to the image's top (NORTH, row - 1). ``yaw`` is a rotation
about the vertical axis in radians. Objects are static: they are welded to the world and never move.

Presets (``"uncluttered"``: 4 primitives, ``"cluttered"``: 10 primitives, ``"mesh"``: 5 of the 20
shipped meshes) are drawn by :func:`sample_scene` from a ``numpy.random.Generator``, so an episode's
seed fixes its scene. Sizes are drawn so that every preset object is at least :data:`MIN_OBJECT_HEIGHT`
tall (the fingertips hang below that and so always touch it) and at most :data:`MAX_OBJECT_HEIGHT` (the
fingers can still swing over it); objects are placed inside the camera's view without overlapping.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

PRIMITIVE_TYPES = ("box", "cylinder", "sphere", "capsule", "ellipsoid")
PRESETS = {"uncluttered": 4, "cluttered": 10, "mesh": 5}

# Geometry limits shared with envs.sim (metres). The table top is a square of TABLE_HALF_SIZE around
# the origin; the camera sees VIEW_SIZE x VIEW_SIZE of it.
TABLE_HALF_SIZE = 0.45
VIEW_SIZE = 0.64
MIN_OBJECT_HEIGHT = 0.03  # of preset objects; a user's lower object may pass under the fingertips
MAX_OBJECT_HEIGHT = 0.13
MAX_FOOTPRINT_RADIUS = 0.15
MIN_SIZE = 0.003

# Preset size ranges, half-extents in metres (MuJoCo's size convention). Heights span 3-10 cm, the
# footprint 3-10 cm across, like the household objects of the paper's real-robot experiment.
_HALF = (0.015, 0.05)  # box half-extent range along x and y
_HALF_HEIGHT = (0.015, 0.05)  # half-height range (boxes, cylinders)
_RADIUS = (0.015, 0.045)
_SPHERE_RADIUS = (0.02, 0.045)
_CAPSULE_RADIUS = (0.015, 0.03)
_CAPSULE_HALF_LENGTH = (0.015, 0.05)
_ELLIPSOID_AXES = (0.02, 0.05)
_ELLIPSOID_HEIGHT = (0.015, 0.045)
# Gap kept between footprints of preset objects and from the edge of the view.
_GAP = 0.01
_EDGE_MARGIN = 0.02
_SIZE_COUNT = {"box": 3, "cylinder": 2, "sphere": 1, "capsule": 2, "ellipsoid": 3}
_SIZE_MEANING = {
    "box": "(half_x, half_y, half_z)",
    "cylinder": "(radius, half_height)",
    "sphere": "(radius,)",
    "capsule": "(radius, half_length) of a capsule lying on the table along its local x axis",
    "ellipsoid": "(semi_x, semi_y, semi_z)",
}


def _finite_number(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{what}: expected a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{what}: expected a finite number, got {value}")
    return value


def _position(position, what: str) -> tuple[float, float]:
    if type(position) is tuple and len(position) == 2 and all(type(v) is float for v in position):
        if not all(math.isfinite(v) for v in position):
            raise ValueError(f"{what}.position: expected finite values, got {list(position)}")
        return position
    try:
        arr = np.asarray(position, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{what}.position: expected (x, y) in metres, got {position!r}") from err
    if arr.shape != (2,):
        raise ValueError(
            f"{what}.position: expected (x, y) in metres (objects rest on the table, z is implied), "
            f"got shape {arr.shape}"
        )
    if not np.isfinite(arr).all():
        raise ValueError(f"{what}.position: expected finite values, got {arr.tolist()}")
    return float(arr[0]), float(arr[1])


@dataclass(frozen=True)
class Primitive:
    """A primitive object resting on the table.

    Args:
        type: one of :data:`PRIMITIVE_TYPES`.
        size: MuJoCo half-sizes in metres: box ``(half_x, half_y, half_z)``, cylinder ``(radius,
            half_height)`` (upright), sphere ``(radius,)``, capsule ``(radius, half_length)`` (lying on
            the table along its local x axis), ellipsoid ``(semi_x, semi_y, semi_z)``.
        position: ``(x, y)`` of its centre on the table, metres.
        yaw: rotation about the vertical axis, radians.
        rgba: optional colour (only the renderer of a GL viewer uses it).
    """

    type: str
    size: tuple[float, ...]
    position: tuple[float, float]
    yaw: float = 0.0
    rgba: tuple[float, float, float, float] | None = None

    def __post_init__(self):
        if not isinstance(self.type, str) or self.type not in PRIMITIVE_TYPES:
            raise ValueError(f"Primitive.type: expected one of {PRIMITIVE_TYPES}, got {self.type!r}")
        size = self.size
        # the presets draw a tuple of Python floats every episode: nothing to convert then
        if type(size) is not tuple or not all(type(s) is float for s in size):
            try:
                size = tuple(float(s) for s in np.atleast_1d(np.asarray(self.size, dtype=np.float64)))
            except (TypeError, ValueError) as err:
                raise TypeError(f"Primitive({self.type}).size: expected numbers, got {self.size!r}") from err
        n = _SIZE_COUNT[self.type]
        if len(size) != n:
            raise ValueError(
                f"Primitive({self.type}).size: expected {n} value(s) {_SIZE_MEANING[self.type]}, got {len(size)}"
            )
        if not all(math.isfinite(s) and s >= MIN_SIZE for s in size):
            raise ValueError(
                f"Primitive({self.type}).size: expected finite half-sizes >= {MIN_SIZE} m, got {list(size)}"
            )
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "position", _position(self.position, f"Primitive({self.type})"))
        object.__setattr__(self, "yaw", _finite_number(self.yaw, f"Primitive({self.type}).yaw"))
        if self.rgba is not None:
            rgba = tuple(float(c) for c in self.rgba)
            if len(rgba) != 4 or not all(0.0 <= c <= 1.0 for c in rgba):
                raise ValueError(f"Primitive.rgba: expected 4 numbers in [0, 1], got {self.rgba!r}")
            object.__setattr__(self, "rgba", rgba)
        h = self.height
        if h > MAX_OBJECT_HEIGHT:
            raise ValueError(
                f"Primitive({self.type}): height {h:.3f} m exceeds the {MAX_OBJECT_HEIGHT} m the fingers can "
                "swing over (the hand moves in a plane just above it)"
            )
        if self.footprint_radius > MAX_FOOTPRINT_RADIUS:
            raise ValueError(
                f"Primitive({self.type}): footprint radius {self.footprint_radius:.3f} m exceeds "
                f"{MAX_FOOTPRINT_RADIUS} m"
            )

    @property
    def height(self) -> float:
        """Height of its top above the table, metres."""
        s = self.size
        if self.type in ("box", "ellipsoid"):
            return 2 * s[2]
        if self.type == "cylinder":
            return 2 * s[1]
        return 2 * s[0]  # sphere; capsule lying on its side

    @property
    def center_z(self) -> float:
        """Height of its centre (the MuJoCo geom position) above the table: it rests on ``z = 0``."""
        return self.height / 2

    @property
    def footprint_radius(self) -> float:
        """Radius of a circle around ``position`` that contains its footprint, metres."""
        return _primitive_footprint(self.type, self.size)


def _primitive_footprint(kind: str, s: tuple[float, ...]) -> float:
    if kind == "box":
        return math.hypot(s[0], s[1])
    if kind == "capsule":
        return s[1] + s[0]
    if kind == "ellipsoid":
        return max(s[0], s[1])
    return s[0]


@dataclass(frozen=True)
class MeshObject:
    """A mesh object resting on the table, collided through its convex decomposition.

    Args:
        mesh: a file path (anything trimesh reads), a ``trimesh.Trimesh`` in metres, or the name of one
            of the shipped meshes (``envs.meshes.MESH_NAMES``). It is moved so its footprint is centred on
            ``position`` and its lowest point rests on the table.
        position: ``(x, y)`` on the table, metres.
        yaw: rotation about the vertical axis, radians.
        scale: uniform scale factor applied to the mesh.
    """

    mesh: Any
    position: tuple[float, float]
    yaw: float = 0.0
    scale: float = 1.0
    _asset: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "position", _position(self.position, "MeshObject"))
        object.__setattr__(self, "yaw", _finite_number(self.yaw, "MeshObject.yaw"))
        scale = _finite_number(self.scale, "MeshObject.scale")
        if scale <= 0:
            raise ValueError(f"MeshObject.scale: expected a positive number, got {scale}")
        object.__setattr__(self, "scale", scale)
        if self._asset is None:
            object.__setattr__(self, "_asset", _resolve_mesh(self.mesh))
        lo, hi = self.bounds
        h = hi[2] - lo[2]
        if h > MAX_OBJECT_HEIGHT:
            raise ValueError(
                f"MeshObject({self.asset.name}): height {h:.3f} m (after scale {self.scale}) exceeds the "
                f"{MAX_OBJECT_HEIGHT} m the fingers can swing over"
            )
        if self.footprint_radius > MAX_FOOTPRINT_RADIUS:
            raise ValueError(
                f"MeshObject({self.asset.name}): footprint radius {self.footprint_radius:.3f} m exceeds "
                f"{MAX_FOOTPRINT_RADIUS} m"
            )

    @property
    def asset(self):
        """The ``envs.meshes.MeshAsset`` (surface + convex parts) in its own frame."""
        return self._asset

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        v = np.asarray(self.asset.mesh.vertices) * self.scale
        return v.min(axis=0), v.max(axis=0)

    @property
    def height(self) -> float:
        lo, hi = self.bounds
        return float(hi[2] - lo[2])

    @property
    def footprint_radius(self) -> float:
        return _mesh_footprint(self.asset, self.scale)


def _mesh_footprint(asset, scale: float) -> float:
    v = np.asarray(asset.mesh.vertices)[:, :2] * scale
    return float(np.sqrt((v**2).sum(axis=1)).max())


def _resolve_mesh(mesh):
    from . import meshes

    if isinstance(mesh, meshes.MeshAsset):
        return mesh
    if isinstance(mesh, str) and mesh in meshes.MESH_NAMES and not os.path.exists(mesh):
        return meshes.load_mesh(mesh)
    if isinstance(mesh, (str, os.PathLike)) or _is_trimesh(mesh):
        return meshes.user_mesh_asset(mesh)
    raise TypeError(
        "MeshObject.mesh: expected a file path, a trimesh.Trimesh or one of the shipped mesh names "
        f"{meshes.MESH_NAMES[:3]}..., got {type(mesh).__name__}"
    )


def _is_trimesh(x) -> bool:
    try:
        import trimesh
    except ImportError:  # pragma: no cover - trimesh is a dependency
        return False
    return isinstance(x, trimesh.Trimesh)


SceneObject = Primitive | MeshObject


@dataclass(frozen=True)
class Scene:
    """A fixed set of objects on the table. Every object must lie on the table top.

    Args:
        objects: :class:`Primitive` and :class:`MeshObject` instances (at least one; at most 64).
    """

    objects: tuple[SceneObject, ...]

    def __post_init__(self):
        if isinstance(self.objects, (Primitive, MeshObject)) or not isinstance(self.objects, Sequence):
            raise TypeError("Scene.objects: expected a list of Primitive / MeshObject")
        objects = tuple(self.objects)
        if not 1 <= len(objects) <= 64:
            raise ValueError(f"Scene.objects: expected 1 to 64 objects, got {len(objects)}")
        for i, obj in enumerate(objects):
            if not isinstance(obj, (Primitive, MeshObject)):
                raise TypeError(
                    f"Scene.objects[{i}]: expected a Primitive or MeshObject, got {type(obj).__name__}"
                )
            x, y = obj.position
            r = obj.footprint_radius
            if abs(x) + r > TABLE_HALF_SIZE or abs(y) + r > TABLE_HALF_SIZE:
                raise ValueError(
                    f"Scene.objects[{i}] ({_label(obj)}) at ({x:.3f}, {y:.3f}) with footprint radius {r:.3f} m "
                    f"is off the table: the table top spans |x|, |y| <= {TABLE_HALF_SIZE} m"
                )
        half_view = VIEW_SIZE / 2
        unseen = [
            i
            for i, obj in enumerate(objects)
            if abs(obj.position[0]) - obj.footprint_radius >= half_view
            or abs(obj.position[1]) - obj.footprint_radius >= half_view
        ]
        if len(unseen) == len(objects):
            raise ValueError(
                f"Scene: every object lies outside the camera's view (|x|, |y| < {half_view} m around the "
                "origin), so the depth image would be blank; move at least one object into the view"
            )
        if unseen:
            warnings.warn(
                f"Scene.objects{unseen} lie outside the camera's view (|x|, |y| < {half_view} m): they are "
                "invisible in the depth image and out of the gripper's reach",
                stacklevel=3,
            )
        object.__setattr__(self, "objects", objects)

    @property
    def has_meshes(self) -> bool:
        return any(isinstance(o, MeshObject) for o in self.objects)


def _label(obj) -> str:
    return obj.type if isinstance(obj, Primitive) else f"mesh {obj.asset.name}"


def check_scene_arg(scene) -> str | Scene:
    """Validate the ``scene=`` argument of an environment: a preset name or a :class:`Scene`."""
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, str):
        if scene not in PRESETS:
            raise ValueError(
                f"scene: unknown preset {scene!r}; expected one of {sorted(PRESETS)} or an envs.Scene"
            )
        return scene
    raise TypeError(
        f"scene: expected a preset name {sorted(PRESETS)} or an envs.Scene, got {type(scene).__name__}"
    )


# --------------------------------------------------------------------------------------------------
# Presets


def _sample_primitive(rng: np.random.Generator) -> tuple[str, tuple[float, ...]]:
    kind = PRIMITIVE_TYPES[int(rng.integers(len(PRIMITIVE_TYPES)))]
    u = rng.uniform
    if kind == "box":
        size = (u(*_HALF), u(*_HALF), u(*_HALF_HEIGHT))
    elif kind == "cylinder":
        size = (u(*_RADIUS), u(*_HALF_HEIGHT))
    elif kind == "sphere":
        size = (u(*_SPHERE_RADIUS),)
    elif kind == "capsule":
        size = (u(*_CAPSULE_RADIUS), u(*_CAPSULE_HALF_LENGTH))
    else:
        size = (u(*_ELLIPSOID_AXES), u(*_ELLIPSOID_AXES), u(*_ELLIPSOID_HEIGHT))
    return kind, tuple(float(s) for s in size)


class _Jammed(Exception):
    pass


def _place(rng: np.random.Generator, radius: float, placed: list[tuple[float, float, float]]):
    """Rejection-sample a centre inside the view whose footprint circle clears the others by ``_GAP``."""
    half = VIEW_SIZE / 2 - _EDGE_MARGIN - radius
    for _ in range(200):
        x, y = rng.uniform(-half, half, size=2)
        if all(math.hypot(x - px, y - py) >= radius + pr + _GAP for px, py, pr in placed):
            return float(x), float(y)
    raise _Jammed


def sample_scene(preset: str, rng: np.random.Generator) -> Scene:
    """Draw a scene of ``preset`` (see :data:`PRESETS`): random types, sizes, positions and yaw.

    Deterministic given ``rng``'s state. Mesh presets draw 5 distinct shipped meshes at scale 1.
    Objects are placed one by one by rejection sampling; when the earlier ones leave no room for the
    next (five 12-20 cm meshes can jam the view), the whole scene is drawn again.
    """
    check_scene_arg(preset)
    for _ in range(100):
        try:
            return _draw_scene(preset, rng)
        except _Jammed:
            continue
    raise RuntimeError(
        f"sample_scene: could not place the {preset!r} objects without overlap in 100 attempts"
    )


def _draw_scene(preset: str, rng: np.random.Generator) -> Scene:
    n = PRESETS[preset]
    placed: list[tuple[float, float, float]] = []
    objects: list[SceneObject] = []
    if preset == "mesh":
        from . import meshes

        names = rng.choice(len(meshes.MESH_NAMES), size=n, replace=False)
        for k in names:
            asset = meshes.load_mesh(meshes.MESH_NAMES[int(k)])
            yaw = float(rng.uniform(-math.pi, math.pi))
            # the footprint does not turn with the yaw: no object is needed to know it
            radius = _mesh_footprint(asset, 1.0)
            x, y = _place(rng, radius, placed)
            placed.append((x, y, radius))
            objects.append(MeshObject(mesh=asset, position=(x, y), yaw=yaw, _asset=asset))
        return Scene(objects=tuple(objects))
    for _ in range(n):
        kind, size = _sample_primitive(rng)
        yaw = float(rng.uniform(-math.pi, math.pi))
        radius = _primitive_footprint(kind, size)
        x, y = _place(rng, radius, placed)
        placed.append((x, y, radius))
        objects.append(Primitive(kind, size, (x, y), yaw))
    return Scene(objects=tuple(objects))
