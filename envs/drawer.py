"""``DrawerOpening-v0``: find a drawer's handle by touch, grasp it and pull the drawer open.

The paper's third task. A mobile manipulator has put its gripper where it saw the handle, but the
cabinet is not where it thought: after the gripper is placed at the *nominal* handle position the
cabinet (and its drawer) is displaced by ``(dx, dz) ~ U[-max_displacement, max_displacement]^2`` in
the plane of the front (0.15 m, as in the paper). The depth camera, fixed in the world and facing the
front, images the displaced cabinet once before any touch, so the handle is seen ``d`` away from where
the gripper is. The hand moves in a plane parallel to the front, its compliant fingers brushing the
front's handle, exactly like the tabletop hand over the table (see :mod:`envs.drawer_sim`).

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
The drawer's runners have :data:`envs.drawer_sim.DRAWER_FRICTION` (2 N) of dry friction, more than ten
times what a compliant finger brushing the handle pushes with (< 0.2 N), so the drawer never moves
unless grasped and pulled.

Observation ``Dict`` and info
-----------------------------
``"depth"`` (H, W) float32 (:func:`envs.drawer_sim.normalise_depth`), ``"belief"`` (H, W) float32,
``"tactile"`` (5, tau, 2) float32, as on the tabletop. info: ``"pixel"`` (true row, col), ``"estimate"``
(argmax belief), ``"is_success"`` (the drawer opened), ``"handle_pixel"`` (float row, col of the handle's
grasp point at the hand's plane), ``"handle_kind"``, ``"displacement"`` (dx, dz metres),
``"drawer_opening"`` (the slide's travel, metres), ``"grasped"`` (this step was a GRASP),
``"max_tracking_error_px"`` and, on a MuJoCo instability, ``"sim_error"`` (the episode ends truncated).

Data for filter training: ``task="walk"`` (``DrawerCore``) runs moves only, and
:func:`generate_drawer_walks` yields random walks in the tabletop walk format, confined to the region
the gripper can be in (the handle +- the displacement range, + one move).
"""

from __future__ import annotations

import inspect
import math
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from tactile_bayes import DegenerateLikelihoodError
from tactile_bayes.actions import ACTION_NAMES, EAST, MOVE_DELTAS, NORTH, NUM_MOVES, SOUTH, WEST
from tactile_bayes.checks import check_int, check_prob, check_sigma

from . import drawer_sim as ds
from . import sim
from .depth_noise import check_depth_noise, preprocess
from .filters import IncompatibleFilterError, available_filters, filter_threads, make_filter, resolve_filter
from .render import render_frame
from .tabletop import (
    MOVES_PER_ACTION,
    TACTILE_LIMIT,
    BatchedCore,
    CoreEnv,
    filter_device,
)
from .vector import TabletopVectorEnv
from .walks import run_walks

GRASP = 4
NUM_ACTIONS = 5
DRAWER_ACTION_NAMES = (*ACTION_NAMES, "GRASP")
TASKS = ("drawer", "walk")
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
# of drawer_sim.set_grip_mode): back off, so that a finger resting on the handle comes free and the
# servo straightens it (without this, 4 of 40 scripted grasps of strap handles failed: the reach
# pushed a finger resting on the strap onto it); reach in, tips 8 mm off the face; close (servo time
# constant GRIP_KV / GRIP_KP = 0.15 s); pull back; hold. (Compliant fingers during the reach did no
# better: 98 of 100 scripted grasps of knobs and of cups, against 199 and 197 of 200 servo-held.)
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
# the hand until it slips off (measured: up to 1.3 px behind its path in 40 scripted grasps); more
# than this is reported as a sim error.
GRASP_TRACKING_LIMIT_PX = 2.0

_DELTAS = np.array(MOVE_DELTAS, dtype=np.int64)
_OTHERS = np.array([[b for b in range(NUM_MOVES) if b != a] for a in range(NUM_MOVES)], dtype=np.int64)
_MAX_PLACE_TRIES = 200
DEFAULT_FILTER_PREFERENCE = ("drawer", "uniform")


def default_filter_name() -> str:
    """The first of :data:`DEFAULT_FILTER_PREFERENCE` that is registered in :mod:`envs.filters`.

    ``"drawer"`` is the shipped learned filter for the drawer front once it is registered; until then
    ``"uniform"`` (exact motion model, uninformative touch), as the tabletop's interim default.
    """
    names = available_filters()
    for name in DEFAULT_FILTER_PREFERENCE:
        if name in names:
            return name
    raise RuntimeError(f"no default drawer filter registered (looked for {DEFAULT_FILTER_PREFERENCE})")


def _resolve_drawer_filter(spec, *, batch_size: int, transition_noise: float, env_info: dict[str, Any]):
    """``filter=`` as :func:`envs.filters.resolve_filter` reads it, with the drawer's default for None: the
    first registered name of :data:`DEFAULT_FILTER_PREFERENCE` that fits the environment's settings (a
    shipped filter trained for another tau or image size is skipped with a warning)."""
    if spec is not None:
        return resolve_filter(
            spec, batch_size=batch_size, transition_noise=transition_noise, env_info=env_info
        )
    names = available_filters()
    for name in DEFAULT_FILTER_PREFERENCE:
        if name not in names:
            continue
        try:
            return make_filter(
                name, batch_size=batch_size, transition_noise=transition_noise, env_info=env_info
            )
        except IncompatibleFilterError as err:
            warnings.warn(f"default drawer filter skipped: {err}", stacklevel=4)
    raise RuntimeError(
        f"no default drawer filter fits this environment (looked for {DEFAULT_FILTER_PREFERENCE})"
    )


def check_action(action, num_actions: int = NUM_ACTIONS) -> int:
    """A single action: an integer in ``0..num_actions - 1`` (NORTH, SOUTH, EAST, WEST[, GRASP])."""
    a = np.asarray(action)
    names = DRAWER_ACTION_NAMES[:num_actions]
    if a.shape != () or a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(
            f"action: expected an integer in 0..{num_actions - 1} {names}, got {action!r} "
            f"(dtype {a.dtype}, shape {a.shape})"
        )
    if not 0 <= int(a) < num_actions:
        raise ValueError(f"action: expected an integer in 0..{num_actions - 1} {names}, got {int(a)}")
    return int(a)


def _check_handles(handles) -> tuple:
    """``handles=``: None (all kinds), a kind, a sequence of kinds, or a fixed :class:`drawer_sim.Handle`."""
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
            f"handles: expected None, a kind {ds.HANDLE_KINDS}, a list of kinds or an envs.drawer_sim.Handle, "
            f"got {type(handles).__name__}"
        ) from err
    if not out:
        raise ValueError("handles: expected at least one handle kind")
    for h in out:
        if not isinstance(h, ds.Handle) and h not in ds.HANDLE_KINDS:
            raise ValueError(f"handles: unknown handle kind {h!r}; expected one of {ds.HANDLE_KINDS}")
    return out


def _check_length(value, name: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{name}: expected a length in metres, got {type(value).__name__}")
    value = float(value)
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{name}: expected a length in [{lo}, {hi}] m, got {value}")
    return value


def _reset_filter_rows(filt, rows: list[int], images: torch.Tensor, priors: torch.Tensor) -> None:
    """Restart filters ``rows`` with ``priors[rows]``; the other rows keep their beliefs.

    Uses the filter's ``reset_rows(rows, images, prior=...)`` (:class:`tactile_bayes.HistogramFilter`'s
    is exact: the other rows are untouched); a filter whose ``reset_rows`` takes no prior, or has none,
    is reset through ``reset(images, prior=...)`` with the continuing rows' beliefs as their prior
    (exact up to float rounding).
    """
    fn = getattr(filt, "reset_rows", None)
    if fn is not None and "prior" in inspect.signature(fn).parameters:
        fn(rows, images, prior=priors)
        return
    mask = torch.zeros(images.shape[0], dtype=torch.bool, device=images.device)
    mask[rows] = True
    prior = torch.where(mask[:, None, None], priors, filt.belief.to(priors.dtype))
    filt.reset(images, prior=prior)


@dataclass
class _Row:
    """One environment's episode state inside a :class:`DrawerCore`."""

    model: mujoco.MjModel | None = None
    data: mujoco.MjData | None = None
    layout: ds.DrawerLayout | None = None
    signature: tuple | None = None
    handle: ds.Handle | None = None
    displacement: np.ndarray = field(default_factory=lambda: np.zeros(2))
    depth_m: np.ndarray | None = None
    depth: np.ndarray | None = None
    prior: np.ndarray | None = None
    pixel: np.ndarray = field(default_factory=lambda: np.zeros(2, np.int64))
    start_pixel: np.ndarray = field(default_factory=lambda: np.zeros(2, np.int64))
    handle_pixel: np.ndarray = field(default_factory=lambda: np.zeros(2))
    state: np.ndarray | None = None
    noise_rng: np.random.Generator | None = None
    steps: int = 0
    done: bool = True
    left: bool = False
    grasped: bool = False
    opened: bool = False
    opening: float = 0.0
    trail: list = field(default_factory=list)
    tactile: np.ndarray | None = None
    estimate: np.ndarray = field(default_factory=lambda: np.zeros(2, np.int64))
    record: dict | None = None
    frozen_belief: np.ndarray | None = None


class DrawerCore(BatchedCore):
    """The batched simulator behind the single and vector drawer environments (cf. ``TabletopCore``).

    Args:
        num_envs: rows (``B``) sharing one batched filter and one ``mujoco.rollout`` call per action.
        task: ``"drawer"`` (``DrawerOpening-v0``) or ``"walk"`` (moves only, reward 0, for data).
        handles: None (every kind, uniformly), a kind, a list of kinds, or a fixed
            :class:`envs.drawer_sim.Handle`; sizes are resampled every episode for kinds.
        filter, transition_noise, observation_noise, depth_noise, image_size, tau, record: as the
            tabletop environments'.
        max_steps: actions before truncation (16, the paper's horizon).
        max_displacement: the cabinet's displacement range, metres per in-plane direction.
        prior_window: side of the uniform initial belief's square, pixels (odd).
        prior_center: ``"gripper"`` (the paper's) or ``"handle"``; see the module docstring.
        nthread: rollout threads.
    """

    def __init__(
        self,
        *,
        num_envs: int,
        task: str = "drawer",
        handles=None,
        filter=None,
        transition_noise: float = 0.0,
        observation_noise: float = 0.0,
        depth_noise=None,
        image_size: int = 64,
        tau: int = 16,
        max_steps: int = MAX_STEPS,
        max_displacement: float = MAX_DISPLACEMENT,
        prior_window: int = PRIOR_WINDOW,
        prior_center: str = "gripper",
        record: bool = False,
        nthread: int = 0,
    ):
        if task not in TASKS:
            raise ValueError(f"task: expected one of {TASKS}, got {task!r}")
        self.task = task
        self.num_actions = NUM_ACTIONS if task == "drawer" else NUM_MOVES
        self.num_envs = check_int(num_envs, "num_envs", 1)
        self.handles = _check_handles(handles)
        self.transition_noise = check_prob(transition_noise, "transition_noise")
        self.observation_noise = check_sigma(observation_noise, "observation_noise")
        self.depth_noise = check_depth_noise(depth_noise)
        self.image_size = check_int(image_size, "image_size", 32, 256)
        self.tau = check_int(tau, "tau", 1, 256)
        self.max_steps = check_int(max_steps, "max_steps", 1)
        self.max_displacement = _check_length(max_displacement, "max_displacement", 0.0, 0.2)
        self.prior_window = check_int(prior_window, "prior_window", 1, self.image_size)
        if self.prior_window % 2 == 0:
            raise ValueError(
                f"prior_window: expected an odd number of pixels (a window centred on a pixel), got {self.prior_window}"
            )
        if prior_center not in PRIOR_CENTERS:
            raise ValueError(f"prior_center: expected one of {PRIOR_CENTERS}, got {prior_center!r}")
        self.prior_center = prior_center
        if not isinstance(record, bool):
            raise TypeError(f"record: expected a bool, got {type(record).__name__}")
        self.record = record
        self.camera = ds.FrontCamera(self.image_size)
        self.pitch = self.camera.pitch(-ds.HAND_DISTANCE)  # metres per pixel at the hand's plane
        if prior_center == "handle":
            need = 2 * math.ceil(self.max_displacement / self.pitch + 0.5) + 1
            if self.prior_window < need:
                raise ValueError(
                    f"prior_window: a window centred on the handle must contain the gripper, which is up to "
                    f"{self.max_displacement} m = {self.max_displacement / self.pitch:.1f} px away in each "
                    f"direction: expected prior_window >= {need}, got {self.prior_window}"
                )
        # the handle's grasp point (and a gripper-centred prior window) must lie inside the image at any
        # draw; a handle-centred window may be clipped by the image's edges, the gripper is always inside
        half = self.prior_window // 2 if prior_center == "gripper" else 0
        reach = START_RANGE / self.pitch + max(self.max_displacement / self.pitch, half) + 1
        if reach > (self.image_size - 1) / 2:
            raise ValueError(
                f"image_size {self.image_size}: the view is too small for max_displacement "
                f"{self.max_displacement} m and prior_window {self.prior_window} (the handle and the "
                "prior window must fit in the image)"
            )
        self.substeps = sim.substeps_per_move(self.tau)
        self.sample_every = self.substeps // self.tau
        self.rows = [_Row() for _ in range(self.num_envs)]
        self.stepper = ds.Stepper(nthread=nthread)
        self.filter = _resolve_drawer_filter(
            filter, batch_size=self.num_envs, transition_noise=self.transition_noise, env_info=self.env_info()
        )
        self._filter_ready = False
        self._beliefs: np.ndarray | None = None
        self.filter_device = filter_device(self.filter)
        self._layouts: dict[tuple, ds.DrawerLayout] = {}
        self._grasp_plan = self._grasp_controls_template()

    # -- static information ---------------------------------------------------------------------------
    def env_info(self) -> dict[str, Any]:
        """What a filter factory may need to know about the environment (``task="drawer"`` marks it)."""
        return {
            "task": "drawer",
            "image_size": self.image_size,
            "tau": self.tau,
            "moves_per_action": MOVES_PER_ACTION,
            "substeps_per_move": self.substeps,
            "timestep": sim.TIMESTEP,
            "intrinsic_matrix": self.camera.intrinsic_matrix,
            "extrinsic_matrix": self.camera.extrinsic_matrix,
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

    # -- episodes -----------------------------------------------------------------------------------------
    def _hand_world(self, pixels: np.ndarray) -> np.ndarray:
        """``(..., 2)`` (row, col) -> ``(..., 2)`` (x, z) on the hand's plane (affine: the camera faces it)."""
        c = self.camera.principal
        return np.stack(
            [(pixels[..., 1] - c) * self.pitch, self.camera.centre_z - (pixels[..., 0] - c) * self.pitch],
            axis=-1,
        )

    def _attach(self, row: _Row, model: mujoco.MjModel) -> None:
        sig = sim.size_signature(model)
        if row.data is not None and row.signature == sig:
            mujoco.mj_resetData(model, row.data)
        else:
            row.data = mujoco.MjData(model)
        if sig not in self._layouts:  # every handle kind is padded to the same model sizes
            self._layouts[sig] = ds.drawer_layout(model)
        row.model, row.layout, row.signature = model, self._layouts[sig], sig

    def setup_episode(self, i: int, rng: np.random.Generator) -> None:
        """Draw and build episode ``i``: handle, start pixel, displacement, depth image, prior (no filter reset)."""
        row = self.rows[i]
        seeds = rng.integers(0, 2**63 - 1, size=4)
        handle_rng, depth_rng, place_rng = (np.random.default_rng(int(s)) for s in seeds[:3])
        row.noise_rng = np.random.default_rng(int(seeds[3]))
        choice = self.handles[int(handle_rng.integers(len(self.handles)))]
        handle = choice if isinstance(choice, ds.Handle) else ds.sample_handle(handle_rng, choice)
        row.handle = handle
        n = self.image_size
        centre = np.full(2, (n - 1) // 2, dtype=np.int64)
        k = int(math.floor(START_RANGE / self.pitch))
        start = centre + place_rng.integers(-k, k + 1, size=2)
        hand_xz = self._hand_world(start.astype(np.float64))
        # the gripper is placed where the handle was seen: the handle's grasp point is at the hand
        origin = hand_xz - handle.grasp_point
        self._attach(row, ds.compile_drawer(handle, self.camera, origin))
        m, d, lay = row.model, row.data, row.layout
        cab = m.body("cabinet").id
        hand = np.array([hand_xz[0], -ds.HAND_DISTANCE, hand_xz[1]])
        for _ in range(_MAX_PLACE_TRIES):
            disp = place_rng.uniform(-self.max_displacement, self.max_displacement, size=2)
            # the cabinet is a static body: its place is model.body_pos, read by every mj_kinematics
            m.body_pos[cab] = [origin[0] + disp[0], 0.0, origin[1] + disp[1]]
            sim.set_hand(m, d, lay.base, hand)
            # a displacement that would put a finger inside the handle is redrawn (the robot's gripper
            # cannot start in collision); it happens for ~3% of draws, near the handle only
            if not ds.fingers_touch(m, d, lay):
                break
        else:
            raise RuntimeError(
                f"no displacement with the fingers in free space after {_MAX_PLACE_TRIES} draws"
            )
        row.displacement = disp
        row.state = sim.get_state(m, d, lay.base)
        depth_m = sim.capture_depth(m, d, lay.base, n)
        sim.set_hand(m, d, lay.base, hand)  # capture_depth parked the hand; the state above is the start
        row.depth_m = depth_m
        observed = depth_m
        if self.depth_noise is not None:
            raw = self.depth_noise.corrupt(depth_m, depth_rng)
            observed = preprocess(raw, self.depth_noise, fill_depth=ds.CAMERA_DISTANCE)
        row.depth = ds.normalise_depth(observed).astype(np.float32)
        row.pixel = start.astype(np.int64)
        row.start_pixel = row.pixel.copy()
        # the grasp point moved with the cabinet: (dx, dz) metres = (+col, -row) pixels at the hand's plane
        row.handle_pixel = start + np.array([-disp[1], disp[0]]) / self.pitch
        row.prior = self._prior(row)
        row.steps = 0
        row.done = False
        row.left = row.grasped = row.opened = False
        row.opening = 0.0
        row.trail = [row.pixel.copy()]
        row.tactile = np.zeros((MOVES_PER_ACTION, self.tau, 2), np.float32)
        row.frozen_belief = None
        row.record = None
        if self.record:
            row.record = {
                "pixels": [row.pixel.copy()],
                "actions": [],
                "moved": [],
                "tactile": [],
                "open": True,
            }

    def _prior(self, row: _Row) -> np.ndarray:
        """``(H, W)`` float32: 1 on the ``prior_window`` square around the gripper (or handle) pixel, else 0."""
        n, half = self.image_size, self.prior_window // 2
        c = row.pixel if self.prior_center == "gripper" else np.rint(row.handle_pixel).astype(np.int64)
        prior = np.zeros((n, n), np.float32)
        r0, r1 = max(0, c[0] - half), min(n, c[0] + half + 1)
        c0, c1 = max(0, c[1] - half), min(n, c[1] + half + 1)
        prior[r0:r1, c0:c1] = 1.0
        return prior

    def prior_batch(self) -> torch.Tensor:
        return torch.from_numpy(np.stack([r.prior for r in self.rows])).to(self.filter_device)

    def _reset_filter(self, rows: list[int]) -> None:
        if not self._filter_ready or len(rows) == self.num_envs:
            missing = [i for i, r in enumerate(self.rows) if r.depth is None]
            if missing:  # rows never started cannot be part of the batch
                raise RuntimeError(f"rows {missing} were never reset; reset every environment first")
            self.filter.reset(self.depth_batch(), prior=self.prior_batch())
            self._filter_ready = True
        else:
            _reset_filter_rows(self.filter, list(rows), self.depth_batch(), self.prior_batch())

    # -- physics ------------------------------------------------------------------------------------------
    def _grasp_controls_template(self) -> dict[str, np.ndarray]:
        """Per physics step of GRASP (:data:`GRASP_PHASES`): the servos' target angles ``(nstep, 2)``,
        the hand's offset towards the face as commanded (with the weld's velocity feed-forward) and
        as its reference path ``(nstep,)``."""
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
        ctrl = target[:, None] * ds.CLOSE_SIGN[None, :]
        return {
            "forward": path + sim.WELD_LEAD * lead,
            "path": path,
            "ctrl": ctrl,
            "nstep": np.array(len(path)),
        }

    def _check_rollout(self, out_j: np.ndarray, t0: float, err_px: float, limit: float) -> str | None:
        if not np.isfinite(out_j).all():
            return "MuJoCo state became non-finite (NaN/inf)"
        expected = t0 + np.arange(1, out_j.shape[0] + 1) * sim.TIMESTEP
        if np.abs(out_j[:, 0] - expected).max() > 0.5 * sim.TIMESTEP:
            return "MuJoCo reset the simulation after an instability warning (bad qpos/qvel/qacc)"
        if err_px > limit:
            return f"the hand left its commanded path by {err_px:.2f} px (limit {limit})"
        return None

    def _run_moves(
        self, movers: list[int], actions: np.ndarray, commanded, tactile, errors, track, paths
    ) -> None:
        k = self.substeps
        n_act = len(movers)
        path = np.zeros((n_act, MOVES_PER_ACTION + 1, 2), np.int64)
        moved = np.zeros((n_act, MOVES_PER_ACTION), np.int64)
        for j, i in enumerate(movers):
            row = self.rows[i]
            a = int(actions[i])
            commanded[i] = a
            u = row.noise_rng.random(MOVES_PER_ACTION)
            alt = row.noise_rng.integers(0, NUM_MOVES - 1, size=MOVES_PER_ACTION)
            moved[j] = np.where(u < self.transition_noise, _OTHERS[a][alt], a)
            path[j, 0] = row.pixel
            path[j, 1:] = row.pixel + np.cumsum(_DELTAS[moved[j]], axis=0)
        world = self._hand_world(path.astype(np.float64))  # (n, 6, 2) (x, z)
        frac = (np.arange(1, k + 1) / k)[None, None, :, None]
        seg = (world[:, 1:] - world[:, :-1])[:, :, None, :]
        vel = seg / (k * sim.TIMESTEP)
        target = world[:, :-1, None, :] + frac * seg + sim.WELD_LEAD * vel  # (n, 5, k, 2)
        nu = self.rows[movers[0]].layout.nu
        controls = np.zeros((n_act, MOVES_PER_ACTION * k, nu + 3))  # actuation is disabled while moving
        flat = target.reshape(n_act, -1, 2)
        controls[..., nu] = flat[..., 0]
        controls[..., nu + 1] = -ds.HAND_DISTANCE
        controls[..., nu + 2] = flat[..., 1]
        states0 = np.stack([self.rows[i].state for i in movers])
        out = self.stepper.run_controls(
            [self.rows[i].model for i in movers], states0, controls, [self.rows[i].signature for i in movers]
        )
        lay = self.rows[movers[0]].layout
        base = lay.base
        qv_idx = [base.state_qvel(dof) for dof in base.finger_dof]
        sample_idx = (
            np.arange(MOVES_PER_ACTION)[:, None] * k
            + (np.arange(self.tau)[None, :] + 1) * self.sample_every
            - 1
        )
        readings = out[:, sample_idx[:, :, None], np.asarray(qv_idx)]  # (n, 5, tau, 2)
        hq = base.state_qpos(base.hand_qpos)
        commanded_path = (world[:, :-1, None, :] + frac * seg).reshape(n_act, -1, 2)
        hand_xz = out[:, :, [hq, hq + 2]]
        err = np.linalg.norm(hand_xz - commanded_path, axis=-1)
        err = np.hypot(err, out[:, :, hq + 1] + ds.HAND_DISTANCE)
        err_px = np.where(np.isfinite(err), err, np.inf).max(axis=1) / self.pitch
        for j, i in enumerate(movers):
            row = self.rows[i]
            msg = self._check_rollout(out[j], states0[j, 0], err_px[j], sim.MAX_TRACKING_ERROR_PX)
            if msg is not None:
                errors[i] = msg
                continue
            r = readings[j].astype(np.float32)
            if self.observation_noise > 0:
                r = r + row.noise_rng.normal(0.0, self.observation_noise, size=r.shape).astype(np.float32)
            tactile[i] = np.clip(r, -TACTILE_LIMIT, TACTILE_LIMIT)
            track[i] = err_px[j]
            row.state = out[j, -1].copy()
            row.opening = float(row.state[base.state_qpos(lay.slide_qpos)])
            paths[i] = (path[j], moved[j])

    def _run_grasps(self, graspers: list[int], errors, track) -> None:
        """GRASP (:data:`GRASP_PHASES`) for ``graspers`` in one rollout, grip servos on
        (:func:`drawer_sim.set_grip_mode`), checked like moves: the hand against its path."""
        plan = self._grasp_plan
        nstep = int(plan["nstep"])
        nu = self.rows[graspers[0]].layout.nu
        controls = np.zeros((len(graspers), nstep, nu + 3))
        controls[..., :nu] = plan["ctrl"][None]
        starts = []
        for j, i in enumerate(graspers):
            x, z = self._hand_world(self.rows[i].pixel.astype(np.float64))
            starts.append((x, z))
            controls[j, :, nu] = x
            controls[j, :, nu + 1] = -ds.HAND_DISTANCE + plan["forward"]
            controls[j, :, nu + 2] = z
            ds.set_grip_mode(self.rows[i].model, self.rows[i].layout, True)
        states0 = np.stack([self.rows[i].state for i in graspers])
        try:
            out = self.stepper.run_controls(
                [self.rows[i].model for i in graspers],
                states0,
                controls,
                [self.rows[i].signature for i in graspers],
            )
        finally:
            for i in graspers:
                ds.set_grip_mode(self.rows[i].model, self.rows[i].layout, False)
        lay = self.rows[graspers[0]].layout
        hq = lay.base.state_qpos(lay.base.hand_qpos)
        for j, i in enumerate(graspers):
            row = self.rows[i]
            x, z = starts[j]
            ref = np.stack([np.full(nstep, x), -ds.HAND_DISTANCE + plan["path"], np.full(nstep, z)], axis=1)
            err = np.linalg.norm(out[j, :, hq : hq + 3] - ref, axis=-1)
            err_px = float(np.where(np.isfinite(err), err, np.inf).max() / self.pitch)
            msg = self._check_rollout(out[j], states0[j, 0], err_px, GRASP_TRACKING_LIMIT_PX)
            if msg is not None:
                errors[i] = msg
                continue
            track[i] = err_px
            row.state = out[j, -1].copy()
            row.opening = float(row.state[lay.base.state_qpos(lay.slide_qpos)])
            row.grasped = True
            row.opened = row.opening >= OPEN_THRESHOLD

    # -- stepping -----------------------------------------------------------------------------------------
    def step(self, actions: np.ndarray, active: list[int], resetting: list[int] = (), reset_rngs=()) -> dict:
        """Advance ``active`` rows by one action each; start new episodes in ``resetting`` rows.

        Moves of all moving rows run in one rollout, the GRASPs in another. See ``TabletopCore.step``.
        """
        b = self.num_envs
        for i, rng in zip(resetting, reset_rngs, strict=True):
            self.setup_episode(i, rng)
        for i in active:
            if self.rows[i].done:
                raise RuntimeError(f"environment {i}: the episode has ended; call reset() before step()")
        movers = [i for i in active if int(actions[i]) != GRASP]
        graspers = [i for i in active if int(actions[i]) == GRASP]
        if graspers and self.task != "drawer":
            raise ValueError(f"action: GRASP ({GRASP}) is not an action of the {self.task!r} task")
        commanded = np.zeros((b, MOVES_PER_ACTION), np.int64)
        tactile = np.zeros((b, MOVES_PER_ACTION, self.tau, 2), np.float32)
        errors: dict[int, str] = {}
        track = np.zeros(b)
        paths: dict[int, tuple] = {}
        if movers:
            self._run_moves(movers, actions, commanded, tactile, errors, track, paths)
        if graspers:
            self._run_grasps(graspers, errors, track)

        # rows whose belief must not change this step: sim errors and GRASPs (no pixel move happened)
        for i in list(errors) + graspers:
            self.rows[i].frozen_belief = self._beliefs[i].copy()
        filter_error = None
        obs_t = torch.from_numpy(tactile).to(self.filter_device)
        act_t = torch.from_numpy(commanded).to(self.filter_device)
        with filter_threads():
            try:
                if movers:
                    # the five readings are known together: one likelihood call for all of them
                    self.filter.step_moves(obs_t, act_t)
            except DegenerateLikelihoodError as err:
                filter_error = f"the filter's update was degenerate: {err}"
            if resetting:
                self._reset_filter(list(resetting))
            estimates = self._estimates()
            self._beliefs = self.filter.belief.detach().cpu().numpy()

        rewards = np.zeros(b, np.float64)
        terminated = np.zeros(b, bool)
        truncated = np.zeros(b, bool)
        infos: list[dict] = [{} for _ in range(b)]
        n = self.image_size
        for i in active:
            row = self.rows[i]
            row.steps += 1
            info: dict[str, Any] = {"grasped": i in graspers}
            if i in errors:
                truncated[i] = True
                info["sim_error"] = errors[i]
            elif i in graspers:
                row.tactile = np.zeros((MOVES_PER_ACTION, self.tau, 2), np.float32)
                rewards[i] = float(row.opened)
                terminated[i] = True
            else:
                p, mv = paths[i]
                inside = ((p >= 0) & (p < n)).all(axis=1)
                row.tactile = tactile[i]
                row.pixel = p[-1].copy()
                row.estimate = estimates[i]
                row.left = not inside.all()
                row.trail.extend(q.copy() for q in p[1:])
                if row.record is not None and row.record["open"]:
                    self._append_record(row, p, mv, commanded[i], tactile[i], inside)
                terminated[i] = row.left
            if not terminated[i] and not truncated[i] and row.steps >= self.max_steps:
                truncated[i] = True
            if filter_error is not None:
                truncated[i] = True
                info["filter_error"] = filter_error
            info["max_tracking_error_px"] = float(track[i])
            row.done = bool(terminated[i] or truncated[i])
            infos[i] = {**self.info(i), **info}
        if filter_error is not None:  # the batched belief is undefined for every row now
            for r in self.rows:
                r.done = True
        for i in resetting:
            self.rows[i].estimate = estimates[i]
            infos[i] = self.info(i)
        return {"reward": rewards, "terminated": terminated, "truncated": truncated, "infos": infos}

    # -- outputs ------------------------------------------------------------------------------------------
    def info(self, i: int) -> dict[str, Any]:
        row = self.rows[i]
        return {
            "pixel": row.pixel.copy(),
            "estimate": row.estimate.copy(),
            "is_success": bool(row.opened),
            "handle_pixel": row.handle_pixel.copy(),
            "handle_kind": row.handle.kind,
            "displacement": row.displacement.copy(),
            "drawer_opening": float(row.opening),
        }

    def observation(self, i: int, belief: np.ndarray | None = None) -> dict[str, np.ndarray]:
        row = self.rows[i]
        if belief is None:
            belief = row.frozen_belief
        if belief is None:
            belief = self._beliefs[i]
        return {
            "depth": row.depth.copy(),
            "belief": np.array(belief, dtype=np.float32),
            "tactile": row.tactile.copy(),
        }

    def frame(self, i: int, scale: int = 4) -> np.ndarray:
        row = self.rows[i]
        if row.depth is None:
            raise RuntimeError("render: call reset() first")
        belief = row.frozen_belief if row.frozen_belief is not None else self._beliefs[i]
        goal = np.rint(row.handle_pixel).astype(np.int64)  # drawn as the goal: where a grasp holds
        return render_frame(row.depth, belief, row.trail, row.pixel, row.estimate, goal, scale=scale)

    def observation_space(self) -> spaces.Dict:
        n = self.image_size
        return spaces.Dict(
            {
                "depth": spaces.Box(0.0, 1.0, (n, n), np.float32),
                "belief": spaces.Box(0.0, 1.0, (n, n), np.float32),
                "tactile": spaces.Box(
                    -TACTILE_LIMIT, TACTILE_LIMIT, (MOVES_PER_ACTION, self.tau, 2), np.float32
                ),
            }
        )

    def oracle_actions(self, i: int) -> list[int]:
        """Moves that bring row ``i``'s hand to where a GRASP holds its handle, then GRASP (uses the truth).

        The hand can only reach the lattice ``pixel + 5 k`` (per axis); the lattice point is chosen per
        handle kind to put the handle where the fingers close on it (offsets ``(dx, dz)`` of the hand
        from the handle's grasp point): bar and strap are long, so only ``|dz|`` matters; a knob must lie
        near the diagonal the fingers close along (``|dx - dz|`` small); for a cup both matter. A cup is
        approached from below (a finger coming down onto its hood rests on it), the others vertically
        first. Not an agent: a reference that shows every handle can be opened, and a baseline.
        """
        row = self.rows[i]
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


class DrawerOpeningEnv(CoreEnv):
    """``DrawerOpening-v0`` (see the module docstring). Use it through ``gym.make``.

    Args:
        handles: None (all :data:`envs.drawer_sim.HANDLE_KINDS`), a kind, a list of kinds, or a fixed
            :class:`envs.drawer_sim.Handle`.
        filter: a registered name, a ``tactile_bayes.Filter`` or a factory; None: :func:`default_filter_name`.
        transition_noise, observation_noise, depth_noise, image_size, tau: as the tabletop envs'.
        max_steps: horizon (16).
        max_displacement: displacement range of the cabinet, metres (0.15).
        prior_window, prior_center: the initial belief (11, ``"gripper"``).
        render_mode: None or ``"rgb_array"``.
        record: keep the episode's per-move data for :meth:`episode_record`.
    """

    def __init__(
        self,
        handles=None,
        filter=None,
        transition_noise: float = 0.0,
        observation_noise: float = 0.0,
        depth_noise=None,
        image_size: int = 64,
        tau: int = 16,
        max_steps: int = MAX_STEPS,
        max_displacement: float = MAX_DISPLACEMENT,
        prior_window: int = PRIOR_WINDOW,
        prior_center: str = "gripper",
        render_mode: str | None = None,
        record: bool = False,
    ):
        core = DrawerCore(
            num_envs=1,
            task="drawer",
            handles=handles,
            filter=filter,
            transition_noise=transition_noise,
            observation_noise=observation_noise,
            depth_noise=depth_noise,
            image_size=image_size,
            tau=tau,
            max_steps=max_steps,
            max_displacement=max_displacement,
            prior_window=prior_window,
            prior_center=prior_center,
            record=record,
        )
        self._attach_core(core, NUM_ACTIONS, render_mode)

    def _check_action(self, action) -> int:
        return check_action(action)

    # -- drawer specifics --------------------------------------------------------------------------------
    def pixel_to_world(self, pixels, y: float = -ds.HAND_DISTANCE) -> np.ndarray:
        """``(N, 2)`` ``(row, col)`` -> ``(N, 3)`` points on the plane ``y`` (default: the hand's)."""
        return self._core.camera.pixel_to_world(pixels, y)

    @property
    def handle(self) -> ds.Handle:
        return self._core.rows[0].handle

    @property
    def prior(self) -> np.ndarray:
        """``(H, W)`` the episode's initial-belief window (unnormalised, 0/1)."""
        return self._core.rows[0].prior.copy()

    def oracle_actions(self) -> list[int]:
        """See :meth:`DrawerCore.oracle_actions`."""
        return self._core.oracle_actions(0)


class DrawerVectorEnv(TabletopVectorEnv):
    """``num_envs`` drawer environments stepped together: ``envs.make_vec("DrawerOpening-v0", n)``.

    The tabletop vector env's seeding, autoreset modes and batching, over a :class:`DrawerCore`.
    """

    task = "drawer"
    num_actions = NUM_ACTIONS

    def _make_core(self, num_envs: int, nthread: int, **kwargs):
        return DrawerCore(num_envs=num_envs, task="drawer", nthread=nthread, **kwargs)

    def _check_actions(self, actions) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(
                f"actions: expected {self.num_envs} integers in 0..4 (shape ({self.num_envs},)), "
                f"got dtype {a.dtype}, shape {a.shape}"
            )
        if ((a < 0) | (a >= NUM_ACTIONS)).any():
            raise ValueError(f"actions: expected values in 0..4 {DRAWER_ACTION_NAMES}, got {a.tolist()}")
        return a.astype(np.int64)

    def step(self, actions):
        obs, rewards, terminated, truncated, infos = super().step(actions)
        if self.autoreset_mode == AutoresetMode.DISABLED:
            # the tabletop rule (left or success) misses a failed GRASP, which also terminates
            for i in range(self.num_envs):
                if self._final_obs[i] is not None and self._core.rows[i].grasped:
                    terminated[i], truncated[i] = True, False
        return obs, rewards, terminated, truncated, infos

    def oracle_actions(self, i: int) -> list[int]:
        return self._core.oracle_actions(int(i))

    def pixel_to_world(self, pixels, height: float | None = None) -> np.ndarray:
        return self._core.camera.pixel_to_world(pixels, -ds.HAND_DISTANCE if height is None else height)


# ---------------------------------------------------------------------------------------------------
# Random walks for filter training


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


def _region_actions(pixel: np.ndarray, region: np.ndarray) -> np.ndarray:
    end = pixel[None, :] + MOVES_PER_ACTION * _DELTAS
    ok = ((end >= region[:, 0]) & (end <= region[:, 1])).all(axis=1)
    return np.flatnonzero(ok)


def generate_drawer_walks(
    episodes: int = 8,
    seed: int = 0,
    *,
    actions: int = 32,
    num_envs: int = 8,
    handles=None,
    transition_noise: float = 0.0,
    observation_noise: float = 0.0,
    depth_noise=None,
    image_size: int = 64,
    tau: int = 16,
    max_displacement: float = MAX_DISPLACEMENT,
    first_episode: int = 0,
) -> Iterator[dict[str, np.ndarray]]:
    """Yield random-walk records over drawer fronts, in the format of :func:`analysis.walks.generate_walks`.

    Each record: ``depth`` (H, W) float32, ``pixels`` (T + 1, 2) int16, ``actions`` (T,) int8,
    ``moved`` (T,) int8, ``tactile`` (T, tau, 2) float32 (``T = 5 * actions``), ``seeds`` int64.
    Episode ``i`` is the drawer episode of environment seed ``seed + i`` (same handle, displacement and
    start as ``DrawerOpening-v0`` reset with that seed); its actions are drawn uniformly, seeded by
    ``(seed, i)``, among those whose five moves stay in :func:`walk_region`. A walk that transition noise
    pushes off the image is replaced by candidate seed ``seed + i + k * episodes``.
    """
    if episodes < 0 or first_episode < 0:
        raise ValueError(f"episodes and first_episode must be >= 0, got {episodes}, {first_episode}")
    if first_episode >= episodes:
        return
    core = DrawerCore(
        num_envs=max(1, min(num_envs, episodes - first_episode)),
        task="walk",
        handles=handles,
        filter="uniform",
        transition_noise=transition_noise,
        observation_noise=observation_noise,
        depth_noise=depth_noise,
        image_size=image_size,
        tau=tau,
        max_steps=actions,
        max_displacement=max_displacement,
        record=True,
    )

    def allowed(core: DrawerCore, r: int):
        region = walk_region(core.rows[r].handle_pixel, core.image_size, core.pitch, core.max_displacement)
        return lambda pixel: _region_actions(pixel, region)

    yield from run_walks(core, episodes, seed, actions, first_episode, allowed)
