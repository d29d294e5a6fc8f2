"""The tabletop scene's hooks, shared by ``TactileLocalization-v0`` and ``TactileNavigation-v0``.

A hand moves in a plane :data:`envs.sim.tabletop.HAND_HEIGHT` above a table it cannot see itself on; a
top-down depth image of the table (taken once, before any touch) and the touches of two compliant
fingers are all it has. The state is the hand's pixel; the prior is uniform over where it may start. Every
episode draws its scene (``scene=`` a preset, resampled per episode, or a fixed :class:`envs.Scene`), its
depth noise and a start pixel with both fingers in free space, from streams spawned off the episode's
seed. ``start_margin=k`` draws the start uniformly over the pixels at least ``k`` from every image
edge, and the belief starts uniform over that same central square: the state space the agent is told
about is the table. The default is :data:`DEFAULT_START_MARGIN` (16): the paper's gripper "is positioned
over a table" that the image sees beyond, and only starts away from the edges let any agent reach the
paper's success rates (``analysis.blind_search``: the best blind action sequence touches an object
before leaving from 63 / 77 / 74 % of whole-image starts, 99-100 % at 16). ``start_margin=0`` is the
whole-image variant (start and prior anywhere on the image). Leaving the image ends the episode either
way. ``known_start=True`` is a diagnostic, not the paper's task: the prior is the one-hot of the true
start pixel, so with exact motion (no transition noise) and ``filter="uniform"`` the belief is the true
position's one-hot at every step (the fully observed control), and with a learned filter the belief
starts localised. The tasks differ only in their goal and success: see :mod:`envs.tasks.localization` and
:mod:`envs.tasks.navigation`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tactile_bayes.checks import check_int

from ..core.pipeline import Core, Row, Task
from ..depth_noise import preprocess
from ..scene import PRESETS, Scene, check_scene_arg, sample_scene
from ..sim import tabletop as sim
from ..sim.placement import PrimitivePlacer

MAX_START_TRIES = 1000
DEFAULT_START_MARGIN = 16
"""Pixels between the image edges and the square where episodes start (the table): see the module."""


class TabletopTask(Task):
    """Scene and model setup, the top-down camera's pixel <-> plane map and the mocap controls of the
    tabletop; a task over it adds its success (and goal)."""

    presets = PRESETS

    def __init__(self, scene="uncluttered", start_margin: int = DEFAULT_START_MARGIN, known_start: bool = False):
        self.scene_arg = check_scene_arg(scene)
        self.start_margin = start_margin
        if not isinstance(known_start, bool | np.bool_):
            raise TypeError(f"known_start: expected a bool, got {type(known_start).__name__} {known_start!r}")
        self.known_start = bool(known_start)

    def configure(self, core: Core) -> None:
        n = core.image_size
        # A start this far from every edge can move that far blind before it may leave the image, which
        # is what caps how often any agent finds an object (analysis.blind_search).
        self.start_margin = check_int(self.start_margin, "start_margin", 0, (n - 1) // 2)
        self._start_prior = None
        if self.start_margin:
            m = self.start_margin
            self._start_prior = np.zeros((n, n))
            self._start_prior[m : n - m, m : n - m] = 1.0  # the belief starts uniform where a start can be
        self.camera = sim.Camera(core.image_size)
        self.pitch = self.camera.pitch(sim.HAND_HEIGHT)
        self.fixed_model = None
        self._placers: dict[tuple, PrimitivePlacer] = {}
        if isinstance(self.scene_arg, Scene):
            self.fixed_model = sim.compile_spec(sim.scene_spec(self.scene_arg, self.camera))

    def env_info(self, core: Core) -> dict[str, Any]:
        return {
            **super().env_info(core),
            "camera_height": sim.CAMERA_HEIGHT,
            "depth_max_height": sim.DEPTH_MAX_HEIGHT,
            "pixel_pitch_m": self.pitch,
            "finger_geometry": self._finger_geometry(core.image_size),
        }

    def _finger_geometry(self, n: int) -> dict[str, Any]:
        cam = self.camera
        rr, cc = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        hand = cam.pixel_to_world(np.stack([rr.ravel(), cc.ravel()], axis=1), sim.HAND_HEIGHT)
        down = np.array([0.0, 0.0, -sim.FINGER_LENGTH])
        tips = [cam.world_to_pixel(hand + sim.PIVOT_OFFSETS[i] + down) for i in range(2)]
        centre = np.array([[cam.principal, cam.principal]])
        hand_c = cam.pixel_to_world(centre, sim.HAND_HEIGHT)[0]
        offsets = np.stack(
            [
                cam.world_to_pixel(hand_c + sim.PIVOT_OFFSETS[i] - [0, 0, sim.FINGER_LENGTH])[0] - centre[0]
                for i in range(2)
            ]
        )
        return {
            "tip_offsets_px": offsets,  # (2, 2) (d_row, d_col) of each fingertip at the image centre
            "tip_pixels": np.stack(tips, axis=1).reshape(n, n, 2, 2),  # fingertip (row, col) per hand pixel
            "tip_radius_px": sim.TIP_RADIUS / cam.pitch(sim.TIP_HEIGHT),
            "tip_height_m": sim.TIP_HEIGHT,
            "tip_bottom_m": sim.TIP_HEIGHT - sim.TIP_RADIUS,
            "tip_height_norm": float(sim.height_to_normalised(sim.TIP_HEIGHT)),
            "tip_bottom_norm": float(sim.height_to_normalised(sim.TIP_HEIGHT - sim.TIP_RADIUS)),
            "tip_radius_m": sim.TIP_RADIUS,
            "rod_radius_m": sim.ROD_RADIUS,
            "finger_length_m": sim.FINGER_LENGTH,
            "hand_height_m": sim.HAND_HEIGHT,
            "pivot_offsets_m": sim.PIVOT_OFFSETS.copy(),
            "hinge_axes": sim.HINGE_AXES.copy(),
            "stiffness": sim.FINGER_STIFFNESS,
            "damping": sim.FINGER_DAMPING,
        }

    # -- episodes -------------------------------------------------------------------------------------
    def _new_model(self, core: Core, row: Row, scene_rng: np.random.Generator) -> None:
        if self.fixed_model is not None:
            if row.model is None:
                core.attach(row, self.fixed_model, sim.layout)
            row.scene = self.scene_arg
            return
        scene = sample_scene(self.scene_arg, scene_rng)
        row.scene = scene
        if self.scene_arg == "mesh":
            if row.model is None:
                core.attach(row, sim.mesh_library_model(core.image_size), sim.layout)
            sim.place_library_meshes(row.model, scene)
        elif row.model is None:
            core.attach(row, sim.compile_spec(sim.scene_spec(scene, self.camera)), sim.layout)
        else:
            # A row compiles its model once: compiling cost more than the rest of an episode's setup,
            # and re-placing gives the freshly compiled model's fields exactly (envs.sim.placement).
            placer = self._placers.get(row.signature)
            if placer is None:
                placer = self._placers[row.signature] = PrimitivePlacer(row.model)
            placer.place(row.model, scene)
            core.attach(row, row.model, sim.layout)

    def setup_episode(self, core: Core, row: Row, rng: np.random.Generator) -> None:
        seeds = rng.integers(0, 2**63 - 1, size=4)
        scene_rng, depth_rng, place_rng = (np.random.default_rng(int(s)) for s in seeds[:3])
        row.noise_rng = np.random.default_rng(int(seeds[3]))
        self._new_model(core, row, scene_rng)
        m, d, lay = row.model, row.data, row.layout
        row.depth_m = sim.capture_depth(m, d, lay, core.image_size)
        observed = row.depth_m
        if core.depth_noise is not None:
            raw = core.depth_noise.corrupt(row.depth_m, depth_rng)
            observed = preprocess(raw, core.depth_noise, fill_depth=sim.CAMERA_HEIGHT)
        row.depth = sim.normalise_depth(observed).astype(np.float32)
        n, lo = core.image_size, self.start_margin
        for _ in range(MAX_START_TRIES):
            start = place_rng.integers(lo, n - lo, size=2)
            sim.set_hand(m, d, lay, self.camera.pixel_to_world(start[None], sim.HAND_HEIGHT)[0])
            if not sim.fingers_touch_objects(m, d, lay):
                break
        else:
            raise RuntimeError(
                f"no start pixel with both fingers in free space after {MAX_START_TRIES} draws: the scene "
                "covers (almost) the whole table"
            )
        row.pixel = start.astype(np.int64)
        row.prior = self._start_prior
        if self.known_start:
            row.prior = np.zeros((n, n))
            row.prior[start[0], start[1]] = 1.0
        row.state = sim.get_state(m, d, lay)
        self.place_goal(core, row, place_rng)

    def place_goal(self, core: Core, row: Row, rng: np.random.Generator) -> None:
        """Draw the task's goal (after the start pixel, from the same stream)."""

    # -- moves ----------------------------------------------------------------------------------------
    def plane(self, pixels: np.ndarray) -> np.ndarray:
        return hand_plane(pixels, self.camera)

    def move_controls(self, core: Core, target: np.ndarray) -> np.ndarray:
        mocap = np.empty((*target.shape[:2], 3))
        mocap[..., :2] = target
        mocap[..., 2] = sim.HAND_HEIGHT
        return mocap

    def tracking_error(self, out: np.ndarray, base: sim.Layout, commanded: np.ndarray) -> np.ndarray:
        hq = base.state_qpos(base.hand_qpos)
        return np.linalg.norm(out[:, :, hq : hq + 2] - commanded, axis=-1)

    def pixel_to_world(self, pixels, height: float | None = None) -> np.ndarray:
        """``(N, 2)`` ``(row, col)`` -> ``(N, 3)`` world points on the plane ``z = height`` (default: the hand's)."""
        return self.camera.pixel_to_world(pixels, sim.HAND_HEIGHT if height is None else height)


def pixel_distance(a: np.ndarray, b: np.ndarray) -> int:
    """``|a - b|_1`` of two ``(2,)`` integer pixels, in Python ints: judged for every row after every
    action, where numpy's per-call overhead on two elements outweighs the arithmetic many times."""
    return abs(int(a[0]) - int(b[0])) + abs(int(a[1]) - int(b[1]))


def hand_plane(pixels: np.ndarray, camera: sim.Camera) -> np.ndarray:
    """``(..., 2)`` (row, col) -> ``(..., 2)`` (x, y) metres on the tabletop hand's plane: the camera looks
    straight down, so the map is affine, ``x = (col - c) p``, ``y = -(row - c) p`` (``p`` the pitch there)."""
    c, p = camera.principal, camera.pitch(sim.HAND_HEIGHT)
    return np.stack([(pixels[..., 1] - c) * p, -(pixels[..., 0] - c) * p], axis=-1)


def TabletopCore(*, num_envs: int, task: str = "localization", **kwargs):  # noqa: N802 (the old class's name)
    """The batched :class:`~envs.core.pipeline.Core` of a tabletop task, as ``envs.core.make_core`` builds
    it (``task="walk"``: localization's episodes, moves only, no reward)."""
    from ..core.env import make_core

    if task == "walk":
        return make_core("localization", num_envs=num_envs, walk=True, **kwargs)
    return make_core(task, num_envs=num_envs, **kwargs)
