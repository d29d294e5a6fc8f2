"""The MuJoCo side of ``DrawerOpening-v0``: the cabinet, the drawer and its handles, the front camera, the
grasping hand.

The world (metres; gravity along -z):

* **Cabinet and drawer.** The drawer's front face, closed, lies in the plane ``y = 0`` and faces the
  camera (-y). The drawer is a body on a slide joint whose axis is -y (``q > 0`` is open), range
  ``[0, DRAWER_TRAVEL]``, with the dry friction (``frictionloss``) and damping of real runners; the
  carcass sits :data:`DRAWER_PROUD` behind the face, and a wall behind it fills the
  rest of the view, so every camera ray hits something. Cabinet and drawer are placed at the episode's
  in-plane displacement ``(dx, dz)``; nothing but the drawer can move.
* **Handles** (:data:`HANDLE_KINDS`), fixed to the drawer front, each a few primitives with random
  sizes (:func:`sample_handle`): a round ``"bar"`` on two posts, a mushroom ``"knob"``, a flat
  ``"u_pull"`` strap and a ``"cup"`` pull (a hood open at the bottom, with a lip along its front
  edge that a finger hooks under and a rolled rim on top that the other finger hooks behind: the cup
  of a recessed pull, made proud of the face because fingertips that hover off a flat face can
  neither feel nor reach a pocket sunk into it). Every part a finger closes on stands
  :data:`HANDLE_CLEARANCE` (3.2-3.7 cm) off the face, like real pulls (25-35 mm for fingers), and is
  at least 11 mm thick. Every handle kind is padded to the same number of geoms, so all episodes'
  models have one size and are stepped in one batched rollout.
* **Camera** (:class:`FrontCamera`): the tabletop's pinhole camera turned to face the front from
  :data:`CAMERA_DISTANCE` away, so a 64 x 64 image has 1 cm pixels on the drawer face (0.9 cm at the
  hand's plane), like the tabletop's 1 cm at the table. The image's right is world +x (EAST, col + 1),
  its top world +z (NORTH, row - 1). The depth image is GL-free: the camera's ``rangefinder`` with
  ``data="depth"``, evaluated once per episode by :func:`envs.sim.capture_depth` (the hand parked
  out of view), sensors disabled for physics.
* **Depth normalisation**: ``I = clip((CAMERA_DISTANCE + DEPTH_REFERENCE - depth) / DEPTH_RANGE, 0, 1)``,
  the height above the plane :data:`DEPTH_REFERENCE` behind the closed face (the carcass face is
  0.1, the drawer face 0.3, a handle up to ~0.9; near = high, a fixed metric scale as in the tabletop).
* **Hand**: the tabletop's hand (a free body welded to a mocap target, velocity feed-forward) in the
  plane :data:`HAND_DISTANCE` in front of the face, its two compliant fingers pointing at the front
  with the tabletop's stiffness, damping, inertia, length and radii, pivots on the image diagonal and
  hinges about the other diagonal (so all four moves deflect them). The fingertips hover
  :data:`TIP_DISTANCE` (4.5 cm) off the face: in front of the gap behind every handle (so a sensing
  finger can never hook a handle and drag the drawer: with tips 1.5 cm off the face that happened,
  2-23 cm in 100 random walks) and behind every handle's front (so every handle is felt). Changes
  that make the hand able to grasp a handle, not only feel it:

  - the pivots are :data:`FINGER_SPREAD` (5.3 cm) either side of the centre instead of 2 cm, so the
    fingers straddle a handle the hand is up to 2.25 cm off: one 5-pixel move is 4.5 cm at the hand's
    plane, so a policy can get that close to a handle in each direction, but not closer;
  - each fingertip ends in a claw (a capsule :data:`CLAW_LENGTH` long pointing at the other finger,
    like a curled fingertip) with a crossbar (``2 CLAW_HALF_WIDTH`` long, along the hinge axis), so a
    finger closed against a handle has a hook behind it, over 3 cm of width (without the crossbar a
    knob must lie within ~1 cm of the closing diagonal; 4.5 cm moves cannot guarantee that);
  - the hand has a wrist's rotational inertia (:data:`HAND_INERTIA`): the weld holds its orientation
    with a stiffness proportional to it;
  - each finger has a grip actuator, a position servo (``kp (ctrl - q) - kv q'``, ``ctrl`` the target
    angle) that exists only while gripping: actuation is disabled in the model (a sensing finger feels
    no actuator at all) and :func:`set_grip_mode` enables it, and gives the finger the actuator's own
    inertia, for a GRASP.

Physics: the tabletop's time step, integrator and contact model (frictionless fingertips,
:data:`envs.sim.tabletop.CONTACT_CONDIM`). So the grasp holds by geometry only: a pulled finger drags the
drawer only if its hook is behind a part of the handle (see :data:`envs.tasks.drawer.GRASP_PHASES`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from . import tabletop as sim

# -- geometry of the view ---------------------------------------------------------------------------
CAMERA_DISTANCE = sim.CAMERA_HEIGHT  # camera to the closed drawer face (the tabletop's 2 m)
VIEW_SIZE = 0.64  # metres of drawer face spanned by the image (1 cm pixels at 64 x 64)
VIEW_CENTRE_Z = 0.8  # height of the view's centre above the floor
# Fingertip centres in front of the face while the hand moves: deeper than any handle's clearance
# (HANDLE_CLEARANCE) + the tip radius, so no fingertip ever enters the gap behind a handle and snags
# there (a hooked tip dragged sideways levers the drawer open: measured 2-23 cm with tips 1.5 cm off
# the face), and shallower than every handle's front, so the fingers brush every handle.
TIP_DISTANCE = 0.045
HAND_DISTANCE = sim.FINGER_LENGTH + TIP_DISTANCE  # the hand's plane (finger pivots) in front of the face
# GRASP reaches in by this much: tip centres 8 mm off the face (2 mm clear), in the gap behind a handle
GRASP_REACH = 0.037

# -- depth normalisation ----------------------------------------------------------------------------
DEPTH_REFERENCE = 0.03  # the zero plane, behind the face (carcass face at 0.02)
DEPTH_RANGE = 0.10  # metres mapped to [0, 1]: more than any handle stands off the face (< 6 cm)

# -- the grasping hand -------------------------------------------------------------------------------
FINGER_SPREAD = 0.053  # pivot offset from the hand centre along the image diagonal
CLAW_LENGTH = 0.012  # the inward claw at each fingertip
CLAW_RADIUS = sim.TIP_RADIUS
CLAW_HALF_WIDTH = 0.015  # the crossbar at the claw's end, along the hinge axis
GRIP_KP = 2.0  # N m / rad, the servo's stiffness while gripping
GRIP_KV = 0.3  # N m s / rad
HAND_INERTIA = 0.02  # kg m^2 (see _add_hand)
GRIP_ARMATURE = 2e-3  # kg m^2, the finger's inertia under position control (see set_grip_mode)
GRIP_TORQUE = 2.0  # N m, a safety cap the servo never reaches (see _add_hand)
# Servo target: the tip travels past the hand's centre by 1.5 cm, so either finger alone sweeps the
# whole space between the two, and each finger presses on whatever stops it first.
GRIP_CLOSE_ANGLE = math.asin((FINGER_SPREAD + 0.015) / sim.FINGER_LENGTH)

# -- the drawer -------------------------------------------------------------------------------------------
DRAWER_MASS = 2.0
DRAWER_FRICTION = 2.0  # N, the runners' dry friction: >10x what a compliant finger can push with
DRAWER_DAMPING = 5.0  # N s / m
DRAWER_TRAVEL = 0.35
DRAWER_HALF = (0.30, 0.15)  # the front panel's half width and half height
DRAWER_THICKNESS = 0.02
DRAWER_PROUD = 0.02  # the face stands this far proud of the carcass
CARCASS_HALF = (0.75, 0.25, 0.62)  # half sizes (x, y, z): covers the view at any displacement

_G = mujoco.mjtGeom
_DIAG = np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)  # image NE in the world (+x, +z)
_ANTI = np.array([1.0, 0.0, -1.0]) / math.sqrt(2.0)  # image SE
PIVOT_OFFSETS = np.stack([FINGER_SPREAD * _DIAG, -FINGER_SPREAD * _DIAG])  # (2, 3) hand frame
HINGE_AXES = np.stack([_ANTI, _ANTI])
# A rotation +theta about the anti-diagonal moves a tip pointing at +y towards +diagonal
# (axis x y = diag): finger 0 (at +diag) closes with negative angles, finger 1 with positive ones.
CLOSE_SIGN = np.array([-1.0, 1.0])
PARK_POSITION = sim.PARK_POSITION  # 2.2 m above the view's top edge: out of the picture


# ---------------------------------------------------------------------------------------------------
# Camera


@dataclass(frozen=True)
class FrontCamera(sim.Camera):
    """:class:`envs.sim.Camera` turned to face the drawer: at ``(0, -height, centre_z)`` looking along +y.

    ``height`` is the distance to the plane ``y = 0`` (the closed face) and ``view_size`` the width of
    face the image spans, so the intrinsics (``focal``, ``principal``, ``intrinsic_matrix``) are the
    tabletop camera's. The extrinsics differ: camera x = world x, camera y (down the image) = -world z,
    camera z (forward) = world +y.
    """

    height: float = CAMERA_DISTANCE
    view_size: float = VIEW_SIZE
    centre_z: float = VIEW_CENTRE_Z

    @property
    def position(self) -> np.ndarray:
        return np.array([0.0, -self.height, self.centre_z])

    @property
    def extrinsic_matrix(self) -> np.ndarray:
        """``(3, 4)`` ``M_ext = [R | t]``, world -> camera, ``R`` rows = camera axes in the world."""
        r = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
        t = -r @ self.position
        return np.concatenate([r, t[:, None]], axis=1)

    @property
    def mujoco_quat(self) -> list[float]:
        """Orientation of the MuJoCo camera (which looks along its -z, image up = its +y): +90 deg about x."""
        return [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]

    def pixel_to_world(self, pixels, y: float = -HAND_DISTANCE) -> np.ndarray:
        """``(N, 2)`` ``(row, col)`` -> ``(N, 3)`` points on the plane ``y`` (default: the hand's) that project there.

        With depth ``d = y + height``: ``x = (col - c) d / f``, ``z = centre_z - (row - c) d / f``.
        """
        px = sim.as_points(pixels, 2, "pixels")
        y = float(y)
        if not math.isfinite(y) or y <= -self.height:
            raise ValueError(
                f"pixel_to_world: y must be finite and in front of the camera (> {-self.height} m)"
            )
        d = y + self.height
        x = (px[:, 1] - self.principal) * d / self.focal
        z = self.centre_z - (px[:, 0] - self.principal) * d / self.focal
        return np.stack([x, np.full_like(x, y), z], axis=1)

    def pitch(self, y: float = -HAND_DISTANCE) -> float:
        """Size of one pixel on the plane ``y``, metres."""
        return (y + self.height) / self.focal


def normalise_depth(depth: np.ndarray) -> np.ndarray:
    """``I = clip((CAMERA_DISTANCE + DEPTH_REFERENCE - depth) / DEPTH_RANGE, 0, 1)`` (near = high)."""
    return np.clip(
        (CAMERA_DISTANCE + DEPTH_REFERENCE - np.asarray(depth, np.float64)) / DEPTH_RANGE, 0.0, 1.0
    )


# ---------------------------------------------------------------------------------------------------
# Handles

HANDLE_KINDS = ("bar", "knob", "u_pull", "cup")

# Every handle's gap behind the part a finger closes on (the bar, the knob's head, the strap, the cup's
# lip): at most TIP_DISTANCE - tip radius - 2 mm, so sensing fingertips stay out of it; real pulls leave
# 25-35 mm for fingers.
HANDLE_CLEARANCE = (0.032, TIP_DISTANCE - sim.TIP_RADIUS - 0.002)
# Size ranges (uniform), metres. Each part a finger closes on is at least 11 mm thick, so its front
# stands at least 4 mm proud of the sensing fingertips' inner surface: every handle is felt.
_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    # span: post to post; diameter: of the bar; post: post diameter
    "bar": {
        "span": (0.14, 0.24),
        "diameter": (0.012, 0.018),
        "post": (0.010, 0.014),
        "clearance": HANDLE_CLEARANCE,
    },
    # head: head diameter; thickness: of the head; stem: stem diameter
    "knob": {
        "head": (0.036, 0.050),
        "thickness": (0.012, 0.020),
        "stem": (0.010, 0.016),
        "clearance": HANDLE_CLEARANCE,
    },
    # span: outer width; width: strap width (z); thickness: strap thickness (y)
    "u_pull": {
        "span": (0.12, 0.20),
        "width": (0.012, 0.020),
        "thickness": (0.011, 0.014),
        "clearance": HANDLE_CLEARANCE,
    },
    # width: hood width (x); height: hood height (z); lip: lip height; clearance: face to the lip's back
    "cup": {
        "width": (0.075, 0.10),
        "height": (0.035, 0.050),
        "lip": (0.012, 0.018),
        "clearance": HANDLE_CLEARANCE,
    },
}
CUP_SHELL = 0.005  # the hood's top plate
CUP_LIP = 0.012  # the lip's thickness (y)
CUP_BELOW = 0.033  # the lower fingertip starts this far below the lip
CUP_SIDE_DEPTH = 0.01
CUP_RIM = 0.008  # the rim stands this far above the hood's top


@dataclass(frozen=True)
class Handle:
    """A handle: ``kind`` (one of :data:`HANDLE_KINDS`) and its sizes in metres (see ``_RANGES``).

    The handle's frame is the drawer face's centre (x right, z up, -y out of the face).
    """

    kind: str
    sizes: tuple[tuple[str, float], ...]

    def __post_init__(self):
        if self.kind not in HANDLE_KINDS:
            raise ValueError(f"handle kind: expected one of {HANDLE_KINDS}, got {self.kind!r}")
        names = {k for k, _ in self.sizes}
        if names != set(_RANGES[self.kind]):
            raise ValueError(
                f"{self.kind} handle: expected sizes {sorted(_RANGES[self.kind])}, got {sorted(names)}"
            )
        for k, v in self.sizes:
            if not (isinstance(v, float) and math.isfinite(v) and 0.0 < v < 0.5):
                raise ValueError(
                    f"{self.kind} handle: size {k!r} must be a finite length in (0, 0.5) m, got {v!r}"
                )

    def __getitem__(self, name: str) -> float:
        return dict(self.sizes)[name]

    @property
    def grasp_point(self) -> np.ndarray:
        """``(2,)`` ``(x, z)`` of the hand, relative to the handle's frame, at the middle of where a GRASP holds.

        Bar, knob and strap: their centre (the fingers straddle it). Cup: the lower finger's tip sits
        :data:`CUP_BELOW` under the lip's lower edge, so that closing up and right along the diagonal
        it meets the lip in the middle of the hood's width, its claw behind the lip (the hand is up
        and right of that finger by the pivot offset).
        """
        if self.kind != "cup":
            return np.zeros(2)
        lip_bottom = self["height"] / 2 - self["lip"]
        off = FINGER_SPREAD / math.sqrt(2.0)
        # the lower finger closes up and to the right (along the diagonal): it meets the lip
        # CUP_BELOW - rod radius to the right of where it starts, which is the hood's middle
        return np.array([off - (CUP_BELOW - sim.ROD_RADIUS), lip_bottom - CUP_BELOW + off])


def sample_handle(rng: np.random.Generator, kind: str | None = None) -> Handle:
    """A handle of ``kind`` (uniform over :data:`HANDLE_KINDS` if None) with uniform random sizes."""
    if kind is None:
        kind = HANDLE_KINDS[int(rng.integers(len(HANDLE_KINDS)))]
    if kind not in HANDLE_KINDS:
        raise ValueError(f"handle kind: expected one of {HANDLE_KINDS}, got {kind!r}")
    sizes = tuple((name, float(rng.uniform(lo, hi))) for name, (lo, hi) in _RANGES[kind].items())
    return Handle(kind, sizes)


def _box(body, name: str, centre, half, rgba) -> None:
    g = body.add_geom(name=name, type=_G.mjGEOM_BOX, size=list(half), pos=list(centre))
    g.rgba = rgba
    sim.set_contact(g, sim.OBJECT_BITS)


def _cyl(body, name: str, p0, p1, radius: float, rgba) -> None:
    g = body.add_geom(name=name, type=_G.mjGEOM_CYLINDER, size=[radius, 0.0, 0.0])
    g.fromto = [*p0, *p1]
    g.rgba = rgba
    sim.set_contact(g, sim.OBJECT_BITS)


_FILLER_BITS = (4, 0)
HANDLE_GEOMS = 5  # every handle is padded to this many geoms, so all episodes' models have one size


def _add_handle(drawer, h: Handle) -> None:
    _handle_geoms(drawer, h)
    n = sum(1 for g in drawer.geoms if g.name.startswith("handle_"))
    for k in range(n, HANDLE_GEOMS):
        # inert padding (no contacts, no mass) inside the carcass, where no camera ray reaches: it only
        # gives every handle kind the same model sizes, so the batched rollout can step them together
        # (each at a place of its own: coincident geoms share a bounding-volume leaf, and the number
        # of BVH nodes is one of the sizes that must agree)
        pos = [0.02 * k, 0.2, 0.01 * k]
        g = drawer.add_geom(name=f"filler{k}", type=_G.mjGEOM_SPHERE, size=[0.001, 0.0, 0.0], pos=pos)
        # A collision bit no other geom has in its affinity: it collides with nothing, but counts in
        # the bounding-volume hierarchy like a handle geom (a contype = conaffinity = 0 geom does not).
        g.contype, g.conaffinity = _FILLER_BITS
        g.mass = 0.0


def _handle_geoms(drawer, h: Handle) -> None:
    rgba = [0.75, 0.75, 0.78, 1.0]
    c = h["clearance"]
    if h.kind == "bar":
        r, y = h["diameter"] / 2, -(c + h["diameter"] / 2)
        half = h["span"] / 2
        _cyl(drawer, "handle_bar", (-half - 0.012, y, 0.0), (half + 0.012, y, 0.0), r, rgba)
        for s, side in ((-1, "l"), (1, "r")):
            _cyl(drawer, f"handle_post_{side}", (s * half, 0.0, 0.0), (s * half, y, 0.0), h["post"] / 2, rgba)
    elif h.kind == "knob":
        _cyl(drawer, "handle_stem", (0.0, 0.0, 0.0), (0.0, -c, 0.0), h["stem"] / 2, rgba)
        _cyl(drawer, "handle_head", (0.0, -c, 0.0), (0.0, -c - h["thickness"], 0.0), h["head"] / 2, rgba)
    elif h.kind == "u_pull":
        t, w, half = h["thickness"], h["width"], h["span"] / 2
        _box(drawer, "handle_grip", (0.0, -(c + t / 2), 0.0), (half, t / 2, w / 2), rgba)
        for s, side in ((-1, "l"), (1, "r")):
            _box(
                drawer,
                f"handle_leg_{side}",
                (s * (half - t / 2), -(c + t) / 2, 0.0),
                (t / 2, (c + t) / 2, w / 2),
                rgba,
            )
    else:  # cup: a hood open at the bottom, its lip hanging at the front
        t, lt, hw, hh = CUP_SHELL, CUP_LIP, h["width"] / 2, h["height"] / 2
        depth = c + lt
        _box(drawer, "handle_top", (0.0, -depth / 2, hh - t / 2), (hw, depth / 2, t / 2), rgba)
        _box(drawer, "handle_lip", (0.0, -(c + lt / 2), hh - h["lip"] / 2), (hw, lt / 2, h["lip"] / 2), rgba)
        # the rolled rim along the top's front edge: the upper finger hooks behind it from above
        _box(drawer, "handle_rim", (0.0, -(c + lt / 2), hh + CUP_RIM / 2), (hw, lt / 2, CUP_RIM / 2), rgba)
        # The sides are as tall as the lip and only CUP_SIDE_DEPTH deep, at the front: below and behind
        # them the hood is open, so a grasping fingertip that enters the hood sideways is not caught
        # by them and lifted onto the hood.
        for s, side in ((-1, "l"), (1, "r")):
            centre = (s * (hw - t / 2), -depth + CUP_SIDE_DEPTH / 2, hh - h["lip"] / 2)
            _box(drawer, f"handle_side_{side}", centre, (t / 2, CUP_SIDE_DEPTH / 2, h["lip"] / 2), rgba)


# ---------------------------------------------------------------------------------------------------
# Model building


def _add_hand(spec: mujoco.MjSpec, start) -> None:
    """The tabletop hand (mocap weld) turned to face +y, with wide-set clawed fingers and grip servos."""
    world = spec.worldbody
    world.add_body(name="hand_target", mocap=True, pos=list(start))
    hand = world.add_body(name="hand", pos=list(start), gravcomp=1.0)
    hand.add_freejoint(name="hand_free")
    hand.explicitinertial = True
    hand.mass = 0.3
    hand.ipos = [0.0, 0.0, 0.0]  # at the weld's anchor: accelerating the hand exerts no torque
    # A wrist's inertia, 100x the tabletop hand's: the weld holds the hand's orientation with a
    # stiffness proportional to it, and a gripping servo's reaction torque (up to ~1 N m) turned the
    # tabletop's 2e-4 kg m^2 hand by ~0.25 rad.
    hand.inertia = [HAND_INERTIA] * 3
    palm = hand.add_geom(name="palm", type=_G.mjGEOM_BOX, size=[0.05, 0.01, 0.05], pos=[0.0, -0.012, 0.0])
    palm.contype = palm.conaffinity = 0
    palm.mass = 0.0
    palm.rgba = [0.2, 0.2, 0.25, 1.0]
    length = sim.FINGER_LENGTH
    for i in range(2):
        finger = hand.add_body(name=f"finger{i}", pos=PIVOT_OFFSETS[i].tolist(), gravcomp=1.0)
        finger.explicitinertial = True
        finger.mass = 0.02
        finger.ipos = [0.0, 0.0, 0.0]  # on the hinge axis: base accelerations exert no torque
        finger.inertia = [sim.FINGER_INERTIA] * 3
        finger.add_joint(
            name=f"finger{i}_hinge",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=HINGE_AXES[i].tolist(),
            stiffness=sim.FINGER_STIFFNESS,
            damping=sim.FINGER_DAMPING,
            range=[-sim.FINGER_RANGE, sim.FINGER_RANGE],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        )
        rod = finger.add_geom(name=f"finger{i}_rod", type=_G.mjGEOM_CAPSULE, size=[sim.ROD_RADIUS, 0.0, 0.0])
        rod.fromto = [0.0, 0.0, 0.0, 0.0, length, 0.0]
        tip = finger.add_geom(name=f"finger{i}_tip", type=_G.mjGEOM_SPHERE, size=[sim.TIP_RADIUS, 0.0, 0.0])
        tip.pos = [0.0, length, 0.0]
        inward = -np.sign(PIVOT_OFFSETS[i] @ _DIAG) * _DIAG
        claw = finger.add_geom(name=f"finger{i}_claw", type=_G.mjGEOM_CAPSULE, size=[CLAW_RADIUS, 0.0, 0.0])
        end = np.array([0.0, length, 0.0]) + CLAW_LENGTH * inward
        claw.fromto = [0.0, length, 0.0, *end]
        pad = finger.add_geom(name=f"finger{i}_pad", type=_G.mjGEOM_CAPSULE, size=[CLAW_RADIUS, 0.0, 0.0])
        pad.fromto = [*(end - CLAW_HALF_WIDTH * HINGE_AXES[i]), *(end + CLAW_HALF_WIDTH * HINGE_AXES[i])]
        for g in (rod, tip, claw, pad):
            sim.set_contact(g, sim.FINGER_BITS, priority=1)
            g.mass = 0.0
            g.rgba = [0.85, 0.85, 0.9, 1.0]
        act = spec.add_actuator(name=f"grip{i}", target=f"finger{i}_hinge")
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        # a position servo, force = kp (ctrl - q) - kv q', ctrl the target angle
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        gain = np.zeros(len(act.gainprm))
        gain[0] = GRIP_KP
        bias = np.zeros(len(act.biasprm))
        bias[1:3] = [-GRIP_KP, -GRIP_KV]
        act.gainprm, act.biasprm = gain, bias
        act.ctrlrange = [-sim.FINGER_RANGE, sim.FINGER_RANGE]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-GRIP_TORQUE, GRIP_TORQUE]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    weld = spec.add_equality(name="hand_weld", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY)
    weld.name1, weld.name2 = "hand_target", "hand"
    data = np.zeros(len(weld.data))  # anchor 0, relative pose identity, torquescale 1 (as in envs.sim)
    data[6] = 1.0
    data[10:] = 1.0
    weld.data = data
    weld.solref = [sim.WELD_TIMECONST, 1.0]


def drawer_spec(handle: Handle, displacement, camera: FrontCamera, handle_origin) -> mujoco.MjSpec:
    """The episode's model: the cabinet with its drawer front centred on ``handle_origin + displacement``.

    Args:
        handle: the drawer's handle.
        displacement: ``(dx, dz)`` metres, the cabinet's in-plane offset from its nominal place.
        camera: the front camera (its rangefinder is the depth sensor).
        handle_origin: ``(x, z)`` of the handle's frame (the drawer face's centre) before displacement.
    """
    spec = mujoco.MjSpec()
    spec.modelname = "drawer"
    spec.compiler.degree = False
    opt = spec.option
    opt.timestep = sim.TIMESTEP
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR  # see envs.sim.capture_depth
    # the grip servos exist only while gripping (set_grip_mode): sensing fingers feel no actuator at all
    opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_ACTUATION
    world = spec.worldbody

    wall = world.add_geom(
        name="wall", type=_G.mjGEOM_BOX, size=[4.0, 0.05, 4.0], pos=[0.0, 1.2, camera.centre_z]
    )
    wall.rgba = [0.8, 0.8, 0.75, 1.0]
    sim.set_contact(wall, sim.OBJECT_BITS)

    sim.add_depth_camera(spec, camera, camera.position.tolist(), camera.mujoco_quat)

    ox, oz = float(handle_origin[0] + displacement[0]), float(handle_origin[1] + displacement[1])
    cabinet = world.add_body(name="cabinet", pos=[ox, 0.0, oz])
    cx, cy, cz = CARCASS_HALF
    _box(cabinet, "carcass", (0.0, DRAWER_PROUD + cy, 0.0), (cx, cy, cz), [0.45, 0.33, 0.22, 1.0])
    drawer = cabinet.add_body(name="drawer", pos=[0.0, 0.0, 0.0])
    drawer.explicitinertial = True
    drawer.mass = DRAWER_MASS
    drawer.ipos = [0.0, 0.2, 0.0]
    drawer.inertia = [0.05, 0.05, 0.05]
    drawer.add_joint(
        name="drawer_slide",
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[0.0, -1.0, 0.0],
        range=[0.0, DRAWER_TRAVEL],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        damping=DRAWER_DAMPING,
        frictionloss=DRAWER_FRICTION,
    )
    hx, hz = DRAWER_HALF
    _box(
        drawer,
        "drawer_front",
        (0.0, DRAWER_THICKNESS / 2, 0.0),
        (hx, DRAWER_THICKNESS / 2, hz),
        [0.6, 0.45, 0.3, 1.0],
    )
    _add_handle(drawer, handle)
    _add_hand(spec, PARK_POSITION)
    return spec


def compile_drawer(handle: Handle, camera: FrontCamera, handle_origin) -> mujoco.MjModel:
    """:func:`drawer_spec` compiled, undisplaced: the cabinet is then placed by its ``body_pos``."""
    return sim.compile_spec(drawer_spec(handle, (0.0, 0.0), camera, handle_origin))


@dataclass(frozen=True)
class DrawerLayout:
    """Indices of a compiled drawer model (the tabletop's :class:`envs.sim.Layout` plus the drawer's)."""

    base: sim.Layout
    slide_qpos: int
    finger_geom_ids: np.ndarray  # rods, tips and claws
    nu: int


def drawer_layout(model: mujoco.MjModel) -> DrawerLayout:
    j = model.joint("drawer_slide")
    fingers = [model.geom(f"finger{i}_{p}").id for i in range(2) for p in ("rod", "tip", "claw", "pad")]
    return DrawerLayout(
        base=sim.layout(model),
        slide_qpos=int(j.qposadr[0]),
        finger_geom_ids=np.array(sorted(fingers)),
        nu=int(model.nu),
    )


def set_grip_mode(model: mujoco.MjModel, lay: DrawerLayout, grip: bool) -> None:
    """Switch the fingers between the compliant sensing mode and the gripping mode.

    A compliant finger renders a small inertia (:data:`envs.sim.FINGER_INERTIA`); under position
    control it has the actuator's own (:data:`GRIP_ARMATURE`, added as joint armature). It matters for
    contact: MuJoCo's soft contacts are as stiff as the effective mass behind them, and a 2e-5 kg m^2
    finger pushed by a servo sinks through a bar (measured: 1.7 cm at 2 N), while the gripping
    finger stops on it within a fraction of a millimetre.
    """
    for dof in lay.base.finger_dof:
        model.dof_armature[dof] = GRIP_ARMATURE if grip else 0.0
    off = int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)
    model.opt.disableflags = (model.opt.disableflags & ~off) if grip else (model.opt.disableflags | off)


def fingers_touch(model: mujoco.MjModel, data: mujoco.MjData, lay: DrawerLayout) -> bool:
    """Whether any finger geom (rod, tip or claw) is in contact with anything after ``mj_forward``."""
    if data.ncon == 0:
        return False
    return bool(np.isin(data.contact.geom[: data.ncon], lay.finger_geom_ids).any())


# Each physics step's control while a drawer model runs: ``[ctrl (nu), mocap position (3)]``, in that order.
CONTROL_SPEC = int(mujoco.mjtState.mjSTATE_CTRL) | int(mujoco.mjtState.mjSTATE_MOCAP_POS)
