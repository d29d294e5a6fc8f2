"""The MuJoCo side of the tabletop environments: model building, the depth camera, projection, stepping.

The world (all lengths in metres, the table top at ``z = 0``, the view centred on the origin):

* **Camera.** A pinhole depth camera :data:`CAMERA_HEIGHT` above the table, looking straight down, in a
  body of its own. Its field of view covers :data:`VIEW_SIZE` x :data:`VIEW_SIZE` of the table, so a
  64 x 64 image has 1 cm pixels at the table (and 0.92 cm at the hand's plane: the hand is closer to
  the camera). The image's right is world +x (EAST, col + 1), its top world +y (NORTH, row - 1).
  A high camera with a narrow field of view (like the authors' crop of a wide sensor image to the
  table) keeps the parallax between the hand's plane and the fingertips small; it is exposed in
  ``finger_geometry["tip_pixels"]``.
* **Depth image, GL-free.** A MuJoCo ``rangefinder`` sensor on the camera with ``data="depth"`` casts
  one ray per pixel and returns the depth along the optical axis. It is evaluated once per episode by
  :func:`capture_depth`, with the hand parked above the camera (so it is not in the picture), and all
  sensors are disabled (``mjDSBL_SENSOR``) for physics stepping: a 4096-ray sensor would otherwise run
  at every step. The fingers' readings are taken from the joint velocities of the rollout state
  instead of sensors.
* **Normalisation.** ``I = clip((CAMERA_HEIGHT - depth) / DEPTH_MAX_HEIGHT, 0, 1)``: the height above
  the table over a fixed :data:`DEPTH_MAX_HEIGHT`; the table is 0, near is high (as in the authors'
  robot code, but with a fixed metric scale instead of a per-image min-max, so the same value means
  the same height in every episode).
* **Hand.** A real body with a free joint welded to a mocap body that moves at :data:`HAND_HEIGHT` in
  a plane parallel to the table. The hand itself makes no contacts; a weld (time constant
  :data:`WELD_TIMECONST`) with a velocity feed-forward (the mocap target leads the path by
  ``WELD_LEAD * velocity``, cancelling the weld's steady-state lag) keeps it on the commanded path
  within a few hundredths of a pixel while the fingers touch objects.
* **Fingers.** Two compliant fingers hang below the hand, pivots :data:`FINGER_SPREAD` either side of
  the hand's centre along the image diagonal (north-east and south-west), one hinge each about the
  other diagonal, so a move in any of the four directions has a component in their swing plane and
  deflects them (a hinge parallel to the motion would jam the finger against the object instead).
  Each finger is an actively compliant joint (the paper's hydrostatic gripper): it renders a torsional
  spring-damper (:data:`FINGER_STIFFNESS`, :data:`FINGER_DAMPING`) about its rest angle with a small
  rendered inertia (:data:`FINGER_INERTIA`), its centre of mass on the hinge axis and gravity
  compensated. Hence the readings are ~0 in free space whatever the hand's accelerations, and a
  released finger settles in ~0.15 s (natural frequency 32 rad/s, damping ratio 0.8). Contacts are
  frictionless (see :data:`CONTACT_CONDIM`). The fingertip spheres hang :data:`TIP_HEIGHT` above the
  table, below every preset object.
* **Objects** are static bodies (no joints, welded to the world): they cannot move.

Physics: implicitfast integrator, :data:`TIMESTEP` = 4 ms, :data:`SUBSTEPS_PER_MOVE` = 16 steps per
one-pixel move (64 ms, i.e. 0.14 m/s at the hand's plane; the real robot swept ~2 cm/s), one reading
sample per step. ``python -m analysis.bench --fidelity`` compares the finger angles along sweeps over
primitives with a reference run 10x slower at a 1 ms step; ``tests/test_envs_physics.py`` checks that
the readings are ~0 in free space and large on contact.
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass

import mujoco
import mujoco.rollout
import numpy as np

from ..scene import TABLE_HALF_SIZE, VIEW_SIZE, MeshObject, Primitive, Scene

# -- physics ----------------------------------------------------------------------------------------
TIMESTEP = 0.004
SUBSTEPS_PER_MOVE = 16  # minimum physics steps per one-pixel move; rounded up to a multiple of tau
WELD_TIMECONST = 2 * TIMESTEP  # MuJoCo clamps constraint time constants to >= 2 dt
# Velocity feed-forward. A critically damped weld holds a body moving at v a distance 2 tc v behind its
# target (b v + k r = 0 with b / k = 2 tc); the target of step k is compared with the position before
# the step and the step then advances the body by v dt, so after the step the lag is (2 tc - dt) v.
# Leading the target by that much puts the hand on its path (measured: < 1e-10 px in free space).
WELD_LEAD = 2 * WELD_TIMECONST - TIMESTEP
# Finger-object contacts are frictionless (condim 1): smooth fingertips. With Coulomb friction (even
# mu = 0.02) MuJoCo's soft contacts put the dragged fingertip into a stick-slip limit cycle whose
# velocity spikes swamp the geometric signal, at any time step (seen at dt = 1 ms too); without it the
# readings at dt = 4 ms follow a 1 ms / 10x slower reference. The contact time constant is MuJoCo's
# default 0.02 s: at the minimum (2 dt) the light finger chatters on the surface.
CONTACT_CONDIM = 1
CONTACT_SOLREF = (0.02, 1.0)
CONTACT_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)

# -- geometry ---------------------------------------------------------------------------------------
CAMERA_HEIGHT = 2.0
HAND_HEIGHT = 0.17  # the hand base (finger pivots) above the table: the point that defines the pixel
FINGER_LENGTH = 0.155  # pivot to fingertip centre
TIP_RADIUS = 0.006
ROD_RADIUS = 0.004
TIP_HEIGHT = HAND_HEIGHT - FINGER_LENGTH  # fingertip centre above the table (0.015 m)
FINGER_SPREAD = 0.02  # pivot offset from the hand centre, along the NE-SW diagonal
FINGER_STIFFNESS = 0.02  # N m / rad
FINGER_DAMPING = 0.001  # N m s / rad
FINGER_INERTIA = 2e-5  # kg m^2 about the hinge (rendered by the compliant actuator)
FINGER_RANGE = 1.45  # rad either way
_DIAG = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
_ANTI = np.array([1.0, -1.0, 0.0]) / math.sqrt(2.0)
PIVOT_OFFSETS = np.stack([FINGER_SPREAD * _DIAG, -FINGER_SPREAD * _DIAG])  # (2, 3) in the hand frame
HINGE_AXES = np.stack([_ANTI, _ANTI])  # (2, 3): both fingers swing in the vertical plane of the diagonal

# -- depth normalisation -----------------------------------------------------------------------------
DEPTH_MAX_HEIGHT = 0.15  # height mapped to 1.0; taller than any object (MAX_OBJECT_HEIGHT = 0.13)

PARK_POSITION = (0.0, 0.0, CAMERA_HEIGHT + 1.0)  # where the hand waits while the depth image is taken
MAX_TRACKING_ERROR_PX = 0.5  # a hand further than this from its path is reported as a sim error

_G = mujoco.mjtGeom
PRIMITIVE_GEOMS = {
    "box": _G.mjGEOM_BOX,
    "cylinder": _G.mjGEOM_CYLINDER,
    "sphere": _G.mjGEOM_SPHERE,
    "capsule": _G.mjGEOM_CAPSULE,
    "ellipsoid": _G.mjGEOM_ELLIPSOID,
}
# contype/conaffinity: a contact needs (contype1 & conaffinity2) | (contype2 & conaffinity1). Objects and
# the table are (1, 2) and fingers (2, 1): fingers touch objects, nothing else touches anything.
OBJECT_BITS = (1, 2)
FINGER_BITS = (2, 1)


def substeps_per_move(tau: int) -> int:
    """Physics steps per one-pixel move: the smallest multiple of ``tau`` >= :data:`SUBSTEPS_PER_MOVE`."""
    return tau * max(1, math.ceil(SUBSTEPS_PER_MOVE / tau))


def normalise_depth(depth: np.ndarray) -> np.ndarray:
    """``I = clip((CAMERA_HEIGHT - depth) / DEPTH_MAX_HEIGHT, 0, 1)``: height above the table, near = high."""
    return np.clip((CAMERA_HEIGHT - np.asarray(depth, dtype=np.float64)) / DEPTH_MAX_HEIGHT, 0.0, 1.0)


def height_to_normalised(height_m) -> np.ndarray:
    """A height above the table in metres as a normalised depth value (the inverse of the map above)."""
    return np.clip(np.asarray(height_m, dtype=np.float64) / DEPTH_MAX_HEIGHT, 0.0, 1.0)


def yaw_quat(yaw: float) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation by ``yaw`` about +z."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


# ---------------------------------------------------------------------------------------------------
# Camera


@dataclass(frozen=True)
class Camera:
    """The overhead pinhole camera and its projection ``p ~ M_int M_ext P_w``.

    Pixel coordinates are ``(row, col)`` floats with integer values at pixel centres: pixel ``(r, c)``
    covers ``[r - 0.5, r + 0.5) x [c - 0.5, c + 0.5)``, so ``np.rint`` gives the pixel index.
    """

    image_size: int
    height: float = CAMERA_HEIGHT
    view_size: float = VIEW_SIZE

    @property
    def focal(self) -> float:
        """Focal length in pixels: ``f = N * height / view_size`` (``view_size`` spans ``N`` pixels at z=0)."""
        return self.image_size * self.height / self.view_size

    @property
    def principal(self) -> float:
        """Principal point (both axes), in the pixel-centre convention: ``(N - 1) / 2``."""
        return (self.image_size - 1) / 2.0

    @property
    def fovy_degrees(self) -> float:
        return math.degrees(2.0 * math.atan(self.view_size / 2.0 / self.height))

    @property
    def intrinsic_matrix(self) -> np.ndarray:
        """``(3, 3)`` ``M_int = [[f, 0, c], [0, f, c], [0, 0, 1]]`` mapping camera coordinates
        (x right, y down the image, z forward) to homogeneous ``(col, row, 1)``."""
        f, c = self.focal, self.principal
        return np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])

    @property
    def extrinsic_matrix(self) -> np.ndarray:
        """``(3, 4)`` ``M_ext = [R | t]``: world -> camera. The camera at ``(0, 0, height)`` looks down:
        camera x = world x, camera y (down the image) = -world y, camera z (forward) = -world z."""
        r = np.diag([1.0, -1.0, -1.0])
        t = -r @ np.array([0.0, 0.0, self.height])
        return np.concatenate([r, t[:, None]], axis=1)

    @property
    def projection_matrix(self) -> np.ndarray:
        """``(3, 4)`` ``M_int @ M_ext``."""
        return self.intrinsic_matrix @ self.extrinsic_matrix

    def world_to_pixel(self, points) -> np.ndarray:
        """``(N, 3)`` world points -> ``(N, 2)`` float ``(row, col)``: ``(u, v, w) = M_int M_ext [P_w; 1]``,
        ``col = u / w``, ``row = v / w``."""
        p = as_points(points, 3, "points")
        hom = np.concatenate([p, np.ones((len(p), 1))], axis=1) @ self.projection_matrix.T
        if (hom[:, 2] <= 1e-9).any():
            raise ValueError(
                "world_to_pixel: a point lies at or behind the camera plane (z >= camera height)"
            )
        return np.stack([hom[:, 1] / hom[:, 2], hom[:, 0] / hom[:, 2]], axis=1)

    def pixel_to_world(self, pixels, height: float = HAND_HEIGHT) -> np.ndarray:
        """``(N, 2)`` ``(row, col)`` -> ``(N, 3)``: the point on the plane ``z = height`` that projects there.

        Inverse of :meth:`world_to_pixel` on that plane: with depth ``d = camera_height - height``,
        ``x = (col - c) d / f`` and ``y = -(row - c) d / f``.
        """
        px = as_points(pixels, 2, "pixels")
        height = float(height)
        if not math.isfinite(height) or height >= self.height:
            raise ValueError(f"pixel_to_world: height must be finite and below the camera ({self.height} m)")
        d = self.height - height
        x = (px[:, 1] - self.principal) * d / self.focal
        y = -(px[:, 0] - self.principal) * d / self.focal
        return np.stack([x, y, np.full_like(x, height)], axis=1)

    def pitch(self, height: float = HAND_HEIGHT) -> float:
        """Size of one pixel on the plane ``z = height``, metres."""
        return (self.height - height) / self.focal


def as_points(x, dim: int, name: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name}: expected a numeric array of shape (N, {dim})") from err
    if a.ndim == 1 and a.shape[0] == dim:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != dim:
        raise ValueError(f"{name}: expected shape (N, {dim}), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite values")
    return a


# ---------------------------------------------------------------------------------------------------
# Model building


def set_contact(geom, bits, priority: int = 0) -> None:
    geom.contype, geom.conaffinity = bits
    geom.condim = CONTACT_CONDIM
    geom.priority = priority  # the fingers' contact parameters win over any object's
    geom.solref = list(CONTACT_SOLREF)
    geom.solimp = list(CONTACT_SOLIMP)


def add_depth_camera(spec: mujoco.MjSpec, camera: Camera, pos, quat=None) -> None:
    """The depth camera's body at ``pos`` (orientation ``quat``, default: looking down), its camera and its
    rangefinder, which casts one ray per pixel and returns the depth along the optical axis."""
    body = spec.worldbody.add_body(name="camera_body", pos=list(pos))
    if quat is not None:
        body.quat = quat
    cam = body.add_camera(name="depth_camera")
    cam.fovy = camera.fovy_degrees
    cam.resolution = [camera.image_size, camera.image_size]
    sensor = spec.add_sensor(name="depth", type=mujoco.mjtSensor.mjSENS_RANGEFINDER)
    sensor.objtype = mujoco.mjtObj.mjOBJ_CAMERA
    sensor.objname = "depth_camera"
    sensor.intprm = [1 << int(mujoco.mjtRayDataField.mjRAYDATA_DEPTH), 0, 0]


def base_spec(camera: Camera) -> mujoco.MjSpec:
    """Table, camera + rangefinder, mocap target, hand and fingers; no objects."""
    spec = mujoco.MjSpec()
    spec.modelname = "tabletop"
    spec.compiler.degree = False
    opt = spec.option
    opt.timestep = TIMESTEP
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR  # see capture_depth
    world = spec.worldbody

    table = world.add_geom(name="table", type=_G.mjGEOM_BOX, size=[TABLE_HALF_SIZE, TABLE_HALF_SIZE, 0.02])
    table.pos = [0.0, 0.0, -0.02]
    table.rgba = [0.55, 0.45, 0.35, 1.0]
    set_contact(table, OBJECT_BITS)

    add_depth_camera(spec, camera, [0.0, 0.0, camera.height])

    world.add_body(name="hand_target", mocap=True, pos=[0.0, 0.0, HAND_HEIGHT])
    hand = world.add_body(name="hand", pos=[0.0, 0.0, HAND_HEIGHT], gravcomp=1.0)
    hand.add_freejoint(name="hand_free")
    # centre of mass at the body origin, where the weld acts: accelerating the hand then exerts no torque
    hand.explicitinertial = True
    hand.mass = 0.3
    hand.ipos = [0.0, 0.0, 0.0]
    hand.inertia = [2e-4, 2e-4, 2e-4]
    palm = hand.add_geom(name="palm", type=_G.mjGEOM_BOX, size=[0.03, 0.03, 0.01], pos=[0.0, 0.0, 0.012])
    palm.contype = palm.conaffinity = 0
    palm.mass = 0.0
    palm.rgba = [0.2, 0.2, 0.25, 1.0]
    for i in range(2):
        finger = hand.add_body(name=f"finger{i}", pos=PIVOT_OFFSETS[i].tolist(), gravcomp=1.0)
        finger.explicitinertial = True
        finger.mass = 0.02
        finger.ipos = [0.0, 0.0, 0.0]  # on the hinge axis: base accelerations exert no torque
        finger.inertia = [FINGER_INERTIA] * 3
        finger.add_joint(
            name=f"finger{i}_hinge",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=HINGE_AXES[i].tolist(),
            stiffness=FINGER_STIFFNESS,
            damping=FINGER_DAMPING,
            range=[-FINGER_RANGE, FINGER_RANGE],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        )
        rod = finger.add_geom(name=f"finger{i}_rod", type=_G.mjGEOM_CAPSULE, size=[ROD_RADIUS, 0.0, 0.0])
        rod.fromto = [0.0, 0.0, 0.0, 0.0, 0.0, -FINGER_LENGTH]
        tip = finger.add_geom(name=f"finger{i}_tip", type=_G.mjGEOM_SPHERE, size=[TIP_RADIUS, 0.0, 0.0])
        tip.pos = [0.0, 0.0, -FINGER_LENGTH]
        for g in (rod, tip):
            set_contact(g, FINGER_BITS, priority=1)
            g.mass = 0.0
            g.rgba = [0.85, 0.85, 0.9, 1.0]
    weld = spec.add_equality(name="hand_weld", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY)
    weld.name1, weld.name2 = "hand_target", "hand"
    # the compiled data of an XML <weld> between two coincident bodies: anchor 0, relative pose identity
    # (offset 0, quaternion 1 0 0 0), torquescale 1 (MjSpec's own default asks for neither)
    data = np.zeros(len(weld.data))
    data[6] = 1.0
    data[10:] = 1.0
    weld.data = data
    weld.solref = [WELD_TIMECONST, 1.0]
    return spec


DEFAULT_RGBA = [0.3, 0.55, 0.75, 1.0]
STATIC_MASS = 1.0
STATIC_INERTIA = (1e-3, 1e-3, 1e-3)
# a capsule lies along its body's x axis: its geom z axis turned onto x
CAPSULE_QUAT = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)


def _add_primitive(spec: mujoco.MjSpec, k: int, obj: Primitive) -> None:
    body = spec.worldbody.add_body(name=f"object{k}", pos=[*obj.position, obj.center_z])
    body.quat = yaw_quat(obj.yaw).tolist()
    g = body.add_geom(name=f"object{k}_geom", type=PRIMITIVE_GEOMS[obj.type])
    size = list(obj.size) + [0.0] * (3 - len(obj.size))
    g.size = size
    if obj.type == "capsule":
        g.quat = list(CAPSULE_QUAT)
    g.rgba = list(obj.rgba) if obj.rgba is not None else DEFAULT_RGBA
    set_contact(g, OBJECT_BITS)
    # A static body's inertia is never read by the physics (it has no degree of freedom), so a fixed one
    # changes no trajectory; it makes every compiled field of the object a function of its geometry
    # alone, which lets place_primitives re-place a compiled model instead of compiling a new one.
    body.explicitinertial = True
    body.mass = STATIC_MASS
    body.ipos = [0.0, 0.0, 0.0]
    body.inertia = list(STATIC_INERTIA)


def _add_mesh_body(spec: mujoco.MjSpec, k: int, asset, scale: float, pos, yaw: float, name: str):
    from .. import meshes

    body = spec.worldbody.add_body(name=name, pos=list(pos))
    body.quat = yaw_quat(yaw).tolist()
    geoms = meshes.add_mesh_to_body(
        spec, body, asset, scale=scale, prefix=f"{name}_", rgba=(0.75, 0.55, 0.35, 1.0)
    )
    for g in geoms:
        set_contact(g, OBJECT_BITS)
    return body


_BASE_SPECS: dict[tuple, mujoco.MjSpec] = {}


def _base_spec_copy(camera: Camera) -> mujoco.MjSpec:
    """A fresh copy of :func:`base_spec`, built once per camera: copying a spec is much cheaper than
    building it at every episode, and the copy compiles to the same model byte for byte."""
    key = (camera.image_size, camera.height, camera.view_size)
    spec = _BASE_SPECS.get(key)
    if spec is None:
        spec = _BASE_SPECS[key] = base_spec(camera)
    return spec.copy()


def scene_spec(scene: Scene, camera: Camera) -> mujoco.MjSpec:
    """The full model of a fixed scene: each object a static body of its own."""
    spec = _base_spec_copy(camera)
    for k, obj in enumerate(scene.objects):
        if isinstance(obj, Primitive):
            _add_primitive(spec, k, obj)
        else:
            lo, _ = obj.bounds
            _add_mesh_body(spec, k, obj.asset, obj.scale, (*obj.position, -lo[2]), obj.yaw, f"object{k}")
    return spec


def compile_spec(spec: mujoco.MjSpec) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as err:  # MuJoCo's compiler errors arrive as ValueError
        raise ValueError(f"MuJoCo could not compile the scene: {err}") from err


@functools.lru_cache(maxsize=4)
def _mesh_library_model(image_size: int) -> tuple[mujoco.MjModel, tuple[str, ...]]:
    """All 20 shipped meshes in one model, each a static body parked out of sight (compiled once)."""
    from .. import meshes

    spec = base_spec(Camera(image_size))
    for k, name in enumerate(meshes.MESH_NAMES):
        _add_mesh_body(spec, k, meshes.load_mesh(name), 1.0, _parking_spot(k), 0.0, f"mesh_{name}")
    return compile_spec(spec), tuple(meshes.MESH_NAMES)


def _parking_spot(k: int) -> tuple[float, float, float]:
    # far outside the table and the camera's view, below the table top: never hit by a ray or a finger
    return (10.0 + 1.0 * k, 10.0, -1.0)


def mesh_library_model(image_size: int) -> mujoco.MjModel:
    """A private copy of the mesh-library model for one environment (bodies are moved per episode)."""
    model, _ = _mesh_library_model(image_size)
    return copy.deepcopy(model)


def place_library_meshes(model: mujoco.MjModel, scene: Scene) -> None:
    """Move the library bodies of ``scene``'s meshes onto the table and park every other one.

    Static bodies are placed by ``body_pos`` / ``body_quat``, which ``mj_kinematics`` reads every step;
    their geoms' bounding boxes and BVHs are in the body frame, so nothing else needs updating.
    """
    from .. import meshes

    used = set()
    for obj in scene.objects:
        if not isinstance(obj, MeshObject) or obj.asset.name not in meshes.MESH_NAMES or obj.scale != 1.0:
            raise ValueError("place_library_meshes: only shipped meshes at scale 1 live in the library model")
        bid = model.body(f"mesh_{obj.asset.name}").id
        if bid in used:
            raise ValueError(f"place_library_meshes: mesh {obj.asset.name!r} appears twice")
        used.add(bid)
        lo, _ = obj.bounds
        model.body_pos[bid] = [*obj.position, -lo[2]]
        model.body_quat[bid] = yaw_quat(obj.yaw)
    for k, name in enumerate(meshes.MESH_NAMES):
        bid = model.body(f"mesh_{name}").id
        if bid not in used:
            model.body_pos[bid] = _parking_spot(k)
            model.body_quat[bid] = (1.0, 0.0, 0.0, 0.0)


# ---------------------------------------------------------------------------------------------------
# Indices into a compiled model


@dataclass(frozen=True)
class Layout:
    """Where things live in a compiled tabletop model and its FULLPHYSICS state vector."""

    nq: int
    nv: int
    nstate: int
    hand_qpos: int  # first qpos index of the hand's free joint (x, y, z, qw, qx, qy, qz)
    finger_qpos: tuple[int, int]
    finger_dof: tuple[int, int]
    finger_geom_ids: np.ndarray
    object_bodies: tuple[int, ...]
    sensor_adr: int
    sensor_dim: int
    mocap_id: int

    def state_qpos(self, i: int) -> int:
        return 1 + i

    def state_qvel(self, i: int) -> int:
        return 1 + self.nq + i


def layout(model: mujoco.MjModel) -> Layout:
    j_free = model.joint("hand_free")
    j = [model.joint(f"finger{i}_hinge") for i in range(2)]
    fingers = {model.geom(f"finger{i}_{p}").id for i in range(2) for p in ("rod", "tip")}
    objects = tuple(b for b in range(model.nbody) if model.body(b).name.startswith(("object", "mesh_")))
    s = model.sensor("depth")
    return Layout(
        nq=model.nq,
        nv=model.nv,
        nstate=mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS),
        hand_qpos=int(j_free.qposadr[0]),
        finger_qpos=(int(j[0].qposadr[0]), int(j[1].qposadr[0])),
        finger_dof=(int(j[0].dofadr[0]), int(j[1].dofadr[0])),
        finger_geom_ids=np.array(sorted(fingers)),
        object_bodies=objects,
        sensor_adr=int(s.adr[0]),
        sensor_dim=int(s.dim[0]),
        mocap_id=int(model.body("hand_target").mocapid[0]),
    )


_SIGNATURE_FIELDS = (
    "nq", "nv", "nu", "na", "nbody", "ngeom", "nmesh", "nmeshvert", "nmeshface", "nmeshgraph", "nbvh",
    "nbvhstatic", "nbvhdynamic", "njnt", "neq", "nmocap", "nsensor", "nsensordata", "narena", "nconmax",
    "njmax", "nuserdata", "nplugin", "npluginstate", "nhistory",
)  # fmt: skip


def size_signature(model: mujoco.MjModel) -> tuple:
    """Sizes that must agree for two models to share one MjData (as ``mujoco.rollout`` threads do)."""
    return tuple(int(getattr(model, f)) for f in _SIGNATURE_FIELDS if hasattr(model, f))


# ---------------------------------------------------------------------------------------------------
# Per-episode operations on one (model, data)


def set_hand(model: mujoco.MjModel, data: mujoco.MjData, lay: Layout, position, forward: bool = True) -> None:
    """Teleport the hand (and its mocap target) to ``position`` at rest, fingers at their rest angle,
    then ``mj_forward`` unless ``forward`` is False."""
    data.qpos[:] = model.qpos0
    data.qvel[:] = 0.0
    data.qacc_warmstart[:] = 0.0
    a = lay.hand_qpos
    data.qpos[a : a + 3] = position
    data.qpos[a + 3 : a + 7] = (1.0, 0.0, 0.0, 0.0)
    data.mocap_pos[lay.mocap_id] = position
    data.mocap_quat[lay.mocap_id] = (1.0, 0.0, 0.0, 0.0)
    data.time = 0.0
    if forward:
        mujoco.mj_forward(model, data)


def capture_depth(model: mujoco.MjModel, data: mujoco.MjData, lay: Layout, image_size: int) -> np.ndarray:
    """``(H, W)`` metric depth (along the optical axis) from the camera's rangefinder, hand out of view.

    The sensor stage runs only inside this call: sensors are enabled for one ``mj_forward`` and
    disabled again, so physics steps never cast the rays.
    """
    set_hand(model, data, lay, PARK_POSITION, forward=False)
    flags = model.opt.disableflags
    model.opt.disableflags = flags & ~int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    try:
        mujoco.mj_forward(model, data)
        depth = data.sensordata[lay.sensor_adr : lay.sensor_adr + lay.sensor_dim].copy()
    finally:
        model.opt.disableflags = flags
    depth = depth.reshape(image_size, image_size)
    if (depth < 0).any():  # -1: no surface hit (cannot happen with the table filling the view)
        raise RuntimeError("capture_depth: a camera ray hit nothing; the table must fill the view")
    return depth


def fingers_touch_objects(model: mujoco.MjModel, data: mujoco.MjData, lay: Layout) -> bool:
    """Whether any finger geom is in contact (touching or penetrating) with an object after ``mj_forward``."""
    if data.ncon == 0:
        return False
    geoms = data.contact.geom[: data.ncon]
    return bool(np.isin(geoms, lay.finger_geom_ids).any())


def get_state(model: mujoco.MjModel, data: mujoco.MjData, lay: Layout) -> np.ndarray:
    state = np.empty(lay.nstate)
    mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return state


# ---------------------------------------------------------------------------------------------------
# Batched stepping


class Stepper:
    """Advances several (model, state) pairs by the same number of steps in one ``mujoco.rollout`` call.

    The hand is driven through its mocap position, passed as the rollout's control
    (``mjSTATE_MOCAP_POS``), one target per physics step. Warm starts are reset to zero at the start
    of every call so a trajectory does not depend on which thread's MjData ran it: a row's result is
    a function of its model, initial state and controls only, bit for bit.
    """

    def __init__(self, nthread: int = 0):
        self.nthread = int(nthread)
        self._rollout = mujoco.rollout.Rollout(nthread=self.nthread)
        self._datas: list[mujoco.MjData] = []
        self._signature = None

    def _thread_datas(self, model: mujoco.MjModel, sig: tuple) -> list[mujoco.MjData]:
        n = max(1, self.nthread)
        if sig != self._signature or len(self._datas) != n:
            self._datas = [mujoco.MjData(model) for _ in range(n)]
            self._signature = sig
        return self._datas

    def run(
        self,
        models: list[mujoco.MjModel],
        states: np.ndarray,
        mocap: np.ndarray,
        signatures: list | None = None,
        control_spec: int = int(mujoco.mjtState.mjSTATE_MOCAP_POS),
    ) -> np.ndarray:
        """``states`` ``(B, nstate)``, ``mocap`` ``(B, nstep, 3)`` -> states after each step ``(B, nstep, nstate)``.

        ``signatures`` (the models' :func:`size_signature`, if the caller keeps them) saves recomputing them.
        ``control_spec`` says what each step's control vector holds (default: the mocap position only; the
        drawer adds its grip actuators' ``ctrl`` in front).
        """
        sigs = signatures if signatures is not None else [size_signature(m) for m in models]
        if any(s != sigs[0] for s in sigs[1:]):
            raise RuntimeError("Stepper.run: models of different sizes cannot share rollout threads")
        b, nstep, _ = mocap.shape
        datas = self._thread_datas(models[0], sigs[0])
        out = np.empty((b, nstep, states.shape[1]))
        self._rollout.rollout(
            list(models),
            datas,
            initial_state=np.ascontiguousarray(states, dtype=np.float64),
            control=np.ascontiguousarray(mocap, dtype=np.float64),
            control_spec=control_spec,
            skip_checks=True,
            nstep=nstep,
            initial_warmstart=np.zeros((b, models[0].nv)),
            state=out,
        )
        return out

    def close(self) -> None:
        if self._rollout is not None:
            self._rollout.close()
            self._rollout = None
