"""``DrawerOpening-v0``: find a drawer's handle by touch, grasp it and pull the drawer open.

The paper's third task. A mobile manipulator has put its gripper where it saw the handle, but the
cabinet is not where it thought: after the gripper is placed at the *nominal* handle position the
cabinet (and its drawer) is displaced by ``(dx, dz) ~ U[-max_displacement, max_displacement]^2`` in
the plane of the front (0.15 m, as in the paper). The depth camera, fixed in the world and facing the
front, images the displaced cabinet once before any touch, so the handle is seen ``d`` away from where
the gripper is. The hand moves in a plane parallel to the front, its compliant fingers brushing the
front's handle, exactly like the tabletop hand over the table (see :mod:`envs.sim.drawer`).

State, pixels and prior
-----------------------
The state is the gripper's pixel in the 64 x 64 drawer-front image (the projection of the hand's base,
as on the tabletop). The image spans 0.64 m of the front, so a pixel is 1 cm on the face and 0.90 cm
at the hand's plane, and a 5-pixel move 4.5 cm: the paper's "5 pixels, approximately 5 cm".

The initial belief is uniform over a ``prior_window`` x ``prior_window`` (11 x 11) square of pixels
centred at the gripper's actual pixel (the paper's choice, ``prior_center="gripper"``), clipped to the
image; the true state is its centre, so it always lies inside. This is why the pixel scale can stay at
1 cm: 3 cm pixels (with which an 11 x 11 window would span the +-15 cm of the displacement) would
make a 5-pixel move 15 cm, coarser than any handle is wide, and no policy could align the hand with one.
``prior_center="handle"`` centres the window on the handle's pixel instead (the gripper's *believed*
position, as if the robot trusted its detection); the truth is then up to 15 cm = 16.7 px away, so the
window must be at least ``2 * ceil(max_displacement / hand pixel + 0.5) + 1`` (37 for 15 cm) wide,
and the environment refuses a smaller one.

Actions ``Discrete(5)``
-----------------------
0..3 = NORTH, SOUTH, EAST, WEST: five one-pixel moves at constant velocity with a belief update per
pixel move (``filter.step(reading (B, tau, 2), commanded direction)``), as on the tabletop, including
transition and observation noise. 4 = GRASP, one MuJoCo rollout of :data:`GRASP_PHASES`: the grip
servos switch on, the hand backs off 2 cm (a finger resting on the handle comes free and straightens),
reaches in until the fingertips are 8 mm off the face, the fingers close on what is between them,
and the hand pulls straight back :data:`PULL_DISTANCE` (12 cm) at :data:`PULL_SPEED`.
The drawer opens only if a finger's hook got behind part of the handle: contacts are frictionless,
so nothing else can transmit a pull (a finger closed on nothing, or beside the handle, slides off it).
No belief update happens on GRASP and its tactile observation is zeros.

Rewards and termination: reward 1 if after GRASP the drawer's slide has travelled at least
:data:`OPEN_THRESHOLD` (5 cm; a held drawer follows the 12 cm pull, a slipping grasp moves it
millimetres), else 0. The episode ends (``terminated``) on GRASP, whatever its outcome, and when the
gripper's pixel leaves the image (the workspace), and is ``truncated`` after ``max_steps`` (16) actions.
The drawer's runners have :data:`envs.sim.drawer.DRAWER_FRICTION` (2 N) of dry friction, more than ten
times what a compliant finger brushing the handle pushes with (< 0.2 N), so the drawer never moves
unless grasped and pulled.

Observation ``Dict`` and info
-----------------------------
``"depth"`` (H, W) float32 (:func:`envs.sim.drawer.normalise_depth`), ``"belief"`` (H, W) float32,
``"tactile"`` (5, tau, 2) float32, as on the tabletop. info: ``"pixel"`` (true row, col), ``"estimate"``
(argmax belief), ``"is_success"`` (the drawer opened), ``"handle_pixel"`` (float row, col of the handle's
grasp point at the hand's plane), ``"handle_kind"``, ``"displacement"`` (dx, dz metres),
``"drawer_opening"`` (the slide's travel, metres), ``"grasped"`` (this step was a GRASP),
``"max_tracking_error_px"``, ``"peak_finger_speed"`` (as on the tabletop; 0 after a GRASP) and, on a
MuJoCo instability, ``"sim_error"`` (the episode ends truncated).

Data for filter training: :func:`envs.generate_walks` over this task (``generate_drawer_walks``) yields
random walks in the tabletop walk format, confined to :func:`walk_region` (the handle +- the
displacement range, + one move), where the gripper can be.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tactile_bayes.actions import ACTION_NAMES, EAST, NORTH, SOUTH, WEST
from tactile_bayes.checks import check_int

from ..core.filters import available_filters
from ..core.pipeline import (
    MOVES_PER_ACTION,
    Core,
    Row,
    Task,
    max_error_px,
    on_image_actions,
    rollout_failures,
)
from ..depth_noise import preprocess
from ..sim import drawer as ds
from ..sim import tabletop as sim

GRASP = 4
NUM_ACTIONS = 5
DRAWER_ACTION_NAMES = (*ACTION_NAMES, "GRASP")
MAX_STEPS = 16
MAX_DISPLACEMENT = 0.15
PRIOR_WINDOW = 11
PRIOR_CENTERS = ("gripper", "handle")
# The gripper's nominal place (the handle as first seen) is drawn within +-START_RANGE of the view's
# centre, so the start pixel is not a constant an agent could learn instead of localising.
START_RANGE = 0.05

# -- GRASP --------------------------------------------------------------------------------------------
PULL_DISTANCE = 0.12  # m the hand pulls back, from the plane it moves in
PULL_SPEED = 0.1  # m/s
RETRACT = 0.02  # m: enough for every fingertip to clear every handle's front
# GRASP, one rollout of phases (name, hand offset towards the face at the phase's end [m], duration
# [s], servo target as a closing angle [rad]; the servos are on throughout, with the finger inertia
# of envs.sim.drawer.set_grip_mode): back off, so that a finger resting on the handle comes free and
# the servo straightens it (otherwise the reach pushes a finger resting on a strap onto it); reach in,
# tips 8 mm off the face; close (servo time constant GRIP_KV / GRIP_KP = 0.15 s); pull back; hold.
# Servo-held fingers during the reach, not compliant ones: they grasp knobs and cups more reliably.
# The scripted-grasp counts behind both choices are in docs/notes.md ("Drawer GRASP design").
GRASP_PHASES = (
    ("retract", -RETRACT, 0.1, 0.0),
    ("settle", -RETRACT, 0.15, 0.0),
    ("reach", ds.GRASP_REACH, 0.3, 0.0),
    ("close", ds.GRASP_REACH, 0.4, ds.GRIP_CLOSE_ANGLE),
    ("pull", -PULL_DISTANCE, (ds.GRASP_REACH + PULL_DISTANCE) / PULL_SPEED, ds.GRIP_CLOSE_ANGLE),
    ("hold", -PULL_DISTANCE, 0.1, ds.GRIP_CLOSE_ANGLE),
)
OPEN_THRESHOLD = 0.05  # slide travel that counts as opened
# A finger that meets the handle end-on while the hand reaches in is stiff along its length and stalls
# the hand until it slips off (the lag measured in scripted grasps is in docs/notes.md); more than
# this is reported as a sim error.
GRASP_TRACKING_LIMIT_PX = 2.0
MAX_PLACE_TRIES = 200
DEFAULT_FILTER_PREFERENCE = ("drawer", "uniform")


def default_filter_name() -> str:
    """The first of :data:`DEFAULT_FILTER_PREFERENCE` that is registered in :mod:`envs.core.filters`:
    the shipped learned filter for the drawer front, else ``"uniform"``."""
    names = available_filters()
    for name in DEFAULT_FILTER_PREFERENCE:
        if name in names:
            return name
    raise RuntimeError(f"no default drawer filter registered (looked for {DEFAULT_FILTER_PREFERENCE})")


def check_handles(handles) -> tuple:
    """``handles=``: None (all kinds), a kind, a sequence of kinds, or a fixed :class:`envs.sim.drawer.Handle`."""
    if handles is None:
        return ds.HANDLE_KINDS
    if isinstance(handles, ds.Handle):
        return (handles,)
    if isinstance(handles, str):
        handles = (handles,)
    try:
        out = tuple(handles)
    except TypeError as err:
        raise TypeError(
            f"handles: expected None, a kind {ds.HANDLE_KINDS}, a list of kinds or an envs.sim.drawer.Handle, "
            f"got {type(handles).__name__}"
        ) from err
    if not out:
        raise ValueError("handles: expected at least one handle kind")
    for h in out:
        if not isinstance(h, ds.Handle) and h not in ds.HANDLE_KINDS:
            raise ValueError(f"handles: unknown handle kind {h!r}; expected one of {ds.HANDLE_KINDS}")
    return out


def check_length(value, name: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{name}: expected a length in metres, got {type(value).__name__}")
    value = float(value)
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{name}: expected a length in [{lo}, {hi}] m, got {value}")
    return value


def walk_region(
    handle_pixel: np.ndarray, image_size: int, pitch: float, max_displacement: float
) -> np.ndarray:
    """``(2, 2)`` ``[[row_lo, row_hi], [col_lo, col_hi]]`` (inclusive): the pixels a drawer walk may visit.

    The gripper starts within ``max_displacement`` of the handle in each direction; the region is that
    square around the handle's pixel plus one move (so the walks cover the gripper's whole prior
    and the handle), clipped to the image.
    """
    half = math.ceil(max_displacement / pitch) + MOVES_PER_ACTION
    c = np.rint(handle_pixel).astype(np.int64)
    lo = np.clip(c - half, 0, image_size - 1)
    hi = np.clip(c + half, 0, image_size - 1)
    return np.stack([lo, hi], axis=1)


class DrawerTask(Task):
    """The hooks of ``DrawerOpening-v0`` (see the module docstring).

    Args:
        handles: None (every kind, uniformly), a kind, a list of kinds, or a fixed
            :class:`envs.sim.drawer.Handle`; sizes are resampled every episode for kinds.
        max_displacement: the cabinet's displacement range, metres per in-plane direction.
        prior_window: side of the uniform initial belief's square, pixels (odd).
        prior_center: ``"gripper"`` (the paper's) or ``"handle"``; see the module docstring.
    """

    name = "drawer"
    action_names = DRAWER_ACTION_NAMES
    extra_actions = {GRASP: "run_grasps"}
    default_max_steps = MAX_STEPS
    min_image_size = 32
    filter_preference = DEFAULT_FILTER_PREFERENCE
    control_spec = ds.CONTROL_SPEC

    def __init__(
        self,
        handles=None,
        max_displacement: float = MAX_DISPLACEMENT,
        prior_window: int = PRIOR_WINDOW,
        prior_center: str = "gripper",
    ):
        self.handles = check_handles(handles)
        self.max_displacement = check_length(max_displacement, "max_displacement", 0.0, 0.2)
        self.prior_window = prior_window
        if prior_center not in PRIOR_CENTERS:
            raise ValueError(f"prior_center: expected one of {PRIOR_CENTERS}, got {prior_center!r}")
        self.prior_center = prior_center

    def configure(self, core: Core) -> None:
        n = core.image_size
        self.prior_window = check_int(self.prior_window, "prior_window", 1, n)
        if self.prior_window % 2 == 0:
            raise ValueError(
                f"prior_window: expected an odd number of pixels (a window centred on a pixel), got {self.prior_window}"
            )
        self.camera = ds.FrontCamera(n)
        self.pitch = self.camera.pitch(-ds.HAND_DISTANCE)  # metres per pixel at the hand's plane
        if self.prior_center == "handle":
            need = 2 * math.ceil(self.max_displacement / self.pitch + 0.5) + 1
            if self.prior_window < need:
                raise ValueError(
                    f"prior_window: a window centred on the handle must contain the gripper, which is up to "
                    f"{self.max_displacement} m = {self.max_displacement / self.pitch:.1f} px away in each "
                    f"direction: expected prior_window >= {need}, got {self.prior_window}"
                )
        # the handle's grasp point (and a gripper-centred prior window) must lie inside the image at any
        # draw; a handle-centred window may be clipped by the image's edges, the gripper is always inside
        half = self.prior_window // 2 if self.prior_center == "gripper" else 0
        reach = START_RANGE / self.pitch + max(self.max_displacement / self.pitch, half) + 1
        if reach > (n - 1) / 2:
            raise ValueError(
                f"image_size {n}: the view is too small for max_displacement "
                f"{self.max_displacement} m and prior_window {self.prior_window} (the handle and the "
                "prior window must fit in the image)"
            )
        self.grasp_plan = grasp_controls_template()

    def env_info(self, core: Core) -> dict[str, Any]:
        """What a filter factory may need to know about the environment (``task="drawer"`` marks it)."""
        return {
            "task": "drawer",
            **super().env_info(core),
            "camera_distance": ds.CAMERA_DISTANCE,
            "depth_reference": ds.DEPTH_REFERENCE,
            "depth_range": ds.DEPTH_RANGE,
            "pixel_pitch_m": self.pitch,
            "prior_window": self.prior_window,
            "prior_center": self.prior_center,
            "finger_geometry": {
                "pivot_offsets_m": ds.PIVOT_OFFSETS.copy(),
                "hinge_axes": ds.HINGE_AXES.copy(),
                "finger_length_m": sim.FINGER_LENGTH,
                "tip_distance_m": ds.TIP_DISTANCE,
                "tip_radius_m": sim.TIP_RADIUS,
                "rod_radius_m": sim.ROD_RADIUS,
                "claw_length_m": ds.CLAW_LENGTH,
                "claw_half_width_m": ds.CLAW_HALF_WIDTH,
                "stiffness": sim.FINGER_STIFFNESS,
                "damping": sim.FINGER_DAMPING,
            },
        }

    # -- episodes -------------------------------------------------------------------------------------
    def setup_episode(self, core: Core, row: Row, rng: np.random.Generator) -> None:
        """Handle, start pixel, displacement, depth image and prior of a new episode."""
        seeds = rng.integers(0, 2**63 - 1, size=4)
        handle_rng, depth_rng, place_rng = (np.random.default_rng(int(s)) for s in seeds[:3])
        row.noise_rng = np.random.default_rng(int(seeds[3]))
        choice = self.handles[int(handle_rng.integers(len(self.handles)))]
        handle = choice if isinstance(choice, ds.Handle) else ds.sample_handle(handle_rng, choice)
        row.handle = handle
        n = core.image_size
        centre = np.full(2, (n - 1) // 2, dtype=np.int64)
        k = int(math.floor(START_RANGE / self.pitch))
        start = centre + place_rng.integers(-k, k + 1, size=2)
        hand_xz = self.plane(start.astype(np.float64))
        # the gripper is placed where the handle was seen: the handle's grasp point is at the hand
        origin = hand_xz - handle.grasp_point
        core.attach(row, ds.compile_drawer(handle, self.camera, origin), ds.drawer_layout)
        m, d, lay = row.model, row.data, row.layout
        cab = m.body("cabinet").id
        hand = np.array([hand_xz[0], -ds.HAND_DISTANCE, hand_xz[1]])
        for _ in range(MAX_PLACE_TRIES):
            disp = place_rng.uniform(-self.max_displacement, self.max_displacement, size=2)
            # the cabinet is a static body: its place is model.body_pos, read by every mj_kinematics
            m.body_pos[cab] = [origin[0] + disp[0], 0.0, origin[1] + disp[1]]
            sim.set_hand(m, d, lay.base, hand)
            # a displacement that would put a finger inside the handle is redrawn (the robot's gripper
            # cannot start in collision); it happens for a few per cent of draws, near the handle only
            if not ds.fingers_touch(m, d, lay):
                break
        else:
            raise RuntimeError(
                f"no displacement with the fingers in free space after {MAX_PLACE_TRIES} draws"
            )
        row.displacement = disp
        row.state = sim.get_state(m, d, lay.base)
        row.depth_m = sim.capture_depth(m, d, lay.base, n)
        sim.set_hand(m, d, lay.base, hand)  # capture_depth parked the hand; the state above is the start
        observed = row.depth_m
        if core.depth_noise is not None:
            raw = core.depth_noise.corrupt(row.depth_m, depth_rng)
            observed = preprocess(raw, core.depth_noise, fill_depth=ds.CAMERA_DISTANCE)
        row.depth = ds.normalise_depth(observed).astype(np.float32)
        row.pixel = start.astype(np.int64)
        row.start_pixel = row.pixel.copy()
        # the grasp point moved with the cabinet: (dx, dz) metres = (+col, -row) pixels at the hand's plane
        row.handle_pixel = start + np.array([-disp[1], disp[0]]) / self.pitch
        row.prior = self.prior(core, row)
        row.grasped = row.opened = False
        row.opening = 0.0

    def prior(self, core: Core, row: Row) -> np.ndarray:
        """``(H, W)`` float32: 1 on the ``prior_window`` square around the gripper (or handle) pixel, else 0."""
        n, half = core.image_size, self.prior_window // 2
        c = row.pixel if self.prior_center == "gripper" else np.rint(row.handle_pixel).astype(np.int64)
        prior = np.zeros((n, n), np.float32)
        r0, r1 = max(0, c[0] - half), min(n, c[0] + half + 1)
        c0, c1 = max(0, c[1] - half), min(n, c[1] + half + 1)
        prior[r0:r1, c0:c1] = 1.0
        return prior

    # -- moves ----------------------------------------------------------------------------------------
    def plane(self, pixels: np.ndarray) -> np.ndarray:
        """``(..., 2)`` (row, col) -> ``(..., 2)`` (x, z) on the hand's plane (the camera faces it)."""
        c = self.camera.principal
        return np.stack(
            [(pixels[..., 1] - c) * self.pitch, self.camera.centre_z - (pixels[..., 0] - c) * self.pitch],
            axis=-1,
        )

    def pixel_to_world(self, pixels, y: float | None = None) -> np.ndarray:
        """``(N, 2)`` ``(row, col)`` -> ``(N, 3)`` points on the plane ``y`` (default: the hand's)."""
        return self.camera.pixel_to_world(pixels, -ds.HAND_DISTANCE if y is None else y)

    def move_controls(self, core: Core, target: np.ndarray) -> np.ndarray:
        nu = core.rows[0].layout.nu
        controls = np.zeros((*target.shape[:2], nu + 3))  # actuation is disabled while moving
        controls[..., nu] = target[..., 0]
        controls[..., nu + 1] = -ds.HAND_DISTANCE
        controls[..., nu + 2] = target[..., 1]
        return controls

    def tracking_error(self, out: np.ndarray, base: sim.Layout, commanded: np.ndarray) -> np.ndarray:
        hq = base.state_qpos(base.hand_qpos)
        err = np.linalg.norm(out[:, :, [hq, hq + 2]] - commanded, axis=-1)
        return np.hypot(err, out[:, :, hq + 1] + ds.HAND_DISTANCE)

    def after_move(self, row: Row) -> None:
        row.opening = float(row.state[row.base.state_qpos(row.layout.slide_qpos)])

    # -- GRASP ----------------------------------------------------------------------------------------
    def run_grasps(self, core: Core, graspers: list[int], errors: dict, track: np.ndarray) -> None:
        """GRASP (:data:`GRASP_PHASES`) for ``graspers`` in one rollout, grip servos on
        (:func:`envs.sim.drawer.set_grip_mode`), checked like moves: the hand against its path."""
        rows, plan = core.rows, self.grasp_plan
        nstep = int(plan["nstep"])
        nu = rows[graspers[0]].layout.nu
        xz = self.plane(np.stack([rows[i].pixel for i in graspers]).astype(np.float64))  # (n, 2)
        controls = np.zeros((len(graspers), nstep, nu + 3))
        controls[..., :nu] = plan["ctrl"][None]
        controls[..., nu] = xz[:, None, 0]
        controls[..., nu + 1] = -ds.HAND_DISTANCE + plan["forward"]
        controls[..., nu + 2] = xz[:, None, 1]
        for i in graspers:
            ds.set_grip_mode(rows[i].model, rows[i].layout, True)
        states0 = np.stack([rows[i].state for i in graspers])
        try:
            out = core.stepper.run(
                [rows[i].model for i in graspers],
                states0,
                controls,
                [rows[i].signature for i in graspers],
                control_spec=self.control_spec,
            )
        finally:
            for i in graspers:
                ds.set_grip_mode(rows[i].model, rows[i].layout, False)
        base = rows[graspers[0]].base
        hq = base.state_qpos(base.hand_qpos)
        ref = np.empty((len(graspers), nstep, 3))
        ref[..., 0] = xz[:, None, 0]
        ref[..., 1] = -ds.HAND_DISTANCE + plan["path"]
        ref[..., 2] = xz[:, None, 1]
        err_px = max_error_px(np.linalg.norm(out[:, :, hq : hq + 3] - ref, axis=-1), self.pitch)
        failures = rollout_failures(out, states0[:, 0], err_px, GRASP_TRACKING_LIMIT_PX)
        for j, i in enumerate(graspers):
            if failures[j] is not None:
                errors[i] = failures[j]
                continue
            row = rows[i]
            track[i] = err_px[j]
            row.state = out[j, -1].copy()
            self.after_move(row)
            row.grasped = True
            row.opened = row.opening >= OPEN_THRESHOLD

    # -- outcome and outputs --------------------------------------------------------------------------
    def outcome(self, row: Row) -> tuple[float, bool]:
        if row.grasped:  # the episode ends on GRASP, whatever its outcome
            return float(row.opened), True
        return 0.0, False

    def is_success(self, row: Row) -> bool:
        return bool(row.opened)

    def step_info(self, row: Row, action: int) -> dict[str, Any]:
        return {"grasped": action == GRASP}

    def info(self, row: Row) -> dict[str, Any]:
        return {
            "handle_pixel": row.handle_pixel.copy(),
            "handle_kind": row.handle.kind,
            "displacement": row.displacement.copy(),
            "drawer_opening": float(row.opening),
        }

    def render_goal(self, row: Row) -> np.ndarray:
        return np.rint(row.handle_pixel).astype(np.int64)  # drawn as the goal: where a grasp holds

    def walk_actions(self, core: Core, row: Row):
        region = walk_region(row.handle_pixel, core.image_size, self.pitch, self.max_displacement)
        return lambda pixel: on_image_actions(pixel, region)

    def oracle_actions(self, row: Row) -> list[int]:
        """Moves that bring ``row``'s hand to where a GRASP holds its handle, then GRASP (uses the truth).

        The hand can only reach the lattice ``pixel + 5 k`` (per axis); the lattice point is chosen per
        handle kind to put the handle where the fingers close on it (offsets ``(dx, dz)`` of the hand
        from the handle's grasp point): bar and strap are long, so only ``|dz|`` matters; a knob must lie
        near the diagonal the fingers close along (``|dx - dz|`` small); for a cup both matter. A cup is
        approached from below (a finger coming down onto its hood rests on it), the others vertically
        first. Not an agent: a reference that shows every handle can be opened, and a baseline.
        """
        kind = row.handle.kind
        delta = row.handle_pixel - row.pixel  # (rows, cols) from the hand to the grasp point
        base = np.floor(delta / MOVES_PER_ACTION).astype(np.int64)
        best, best_cost = (0, 0), math.inf
        for kr in range(base[0] - 1, base[0] + 3):
            for kc in range(base[1] - 1, base[1] + 3):
                r = MOVES_PER_ACTION * np.array([kr, kc]) - delta  # hand - grasp point, pixels
                dx, dz = r[1], -r[0]
                if kind in ("bar", "u_pull"):
                    cost = abs(dz) + 1e-3 * abs(dx)
                elif kind == "knob":
                    cost = abs(dx - dz) + 0.5 * abs(dx + dz)
                else:
                    # the lower finger meets the lip dx - dz right of the hood's middle (it closes along
                    # the diagonal), so the region that holds is a parallelogram in (dx, dz); far to the
                    # right the upper finger misses the rim (measured: dx > 3.4 cm failed)
                    cost = max(abs(dz), abs(dx - dz), 0.68 * abs(dx))
                if cost < best_cost:
                    best, best_cost = (kr, kc), cost
        kr, kc = best
        across = [EAST if kc > 0 else WEST] * abs(kc)
        if kind == "cup" and kr > 0:  # from above: overshoot one move down, cross, come up
            return [SOUTH] * (kr + 1) + across + [NORTH, GRASP]
        return [SOUTH if kr > 0 else NORTH] * abs(kr) + across + [GRASP]


def generate_drawer_walks(episodes: int = 8, seed: int = 0, **kwargs):
    """Random walks over drawer fronts (:func:`envs.core.walks.generate_walks` of the drawer task), confined
    to :func:`walk_region`; ``kwargs`` as there (``handles``, ``max_displacement``, noise, ``actions`` ...)."""
    from ..core.walks import generate_walks

    return generate_walks("drawer", episodes, seed, **kwargs)


def grasp_controls_template() -> dict[str, np.ndarray]:
    """Per physics step of GRASP (:data:`GRASP_PHASES`): the servos' target angles ``(nstep, 2)``, the
    hand's offset towards the face as commanded (with the weld's velocity feed-forward) and as its
    reference path ``(nstep,)``."""
    dt = sim.TIMESTEP
    path, lead, target = [], [], []
    at = 0.0
    for _, goal, duration, angle in GRASP_PHASES:
        n = max(1, int(round(duration / dt)))
        path.append(at + (goal - at) * np.arange(1, n + 1) / n)
        lead.append(np.full(n, (goal - at) / (n * dt)))
        target.append(np.full(n, angle))
        at = goal
    path, lead, target = np.concatenate(path), np.concatenate(lead), np.concatenate(target)
    return {
        "forward": path + sim.WELD_LEAD * lead,
        "path": path,
        "ctrl": target[:, None] * ds.CLOSE_SIGN[None, :],
        "nstep": np.array(len(path)),
    }
