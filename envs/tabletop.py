"""The paper's tabletop tasks as gymnasium environments: ``TactileLocalization-v0`` and ``TactileNavigation-v0``.

A hand moves in a plane above a table it cannot see itself on; a depth image of the table (taken
once, before any touch) and the touches of two compliant fingers are all it has. An action moves the
hand 5 pixels (NORTH, SOUTH, EAST, WEST = row - 1, row + 1, col + 1, col - 1) at constant velocity; after
every one-pixel move the environment's Bayes filter is stepped with that move's tactile reading
``(tau, 2)`` (the two fingers' joint velocities, rad/s, sampled ``tau`` times during the move) and the
*commanded* direction, and the last belief is returned.

Observation ``Dict``: ``"depth"`` ``(H, W)`` float32 in [0, 1] (see :func:`envs.sim.normalise_depth`),
``"belief"`` ``(H, W)`` float32 (sums to 1), ``"tactile"`` ``(5, tau, 2)`` float32 (the last action's
five readings in rad/s, saturating at +-:data:`TACTILE_LIMIT`; zeros after reset) and, for navigation,
``"goal"`` ``(H, W)`` float32 one-hot.

Rewards are sparse. Localization: 1 and ``terminated`` when ``|s - argmax belief|_1 <= 1``.
Navigation: 1 and ``terminated`` when ``|s - g|_1 <= 3``. Both: ``terminated`` with reward 0 when the
gripper's pixel leaves the image during an action (checked after every pixel move; that action's
remaining moves are still simulated, the episode is over), and ``truncated`` after ``max_steps``
actions. Success is judged at the end of each action, on the belief the agent receives.

``info``: ``"pixel"`` (true ``(row, col)``), ``"estimate"`` (argmax of the belief), ``"is_success"``,
``"max_tracking_error_px"`` (the hand's largest distance from its commanded path during the action, in
pixels), ``"goal"`` (navigation), and ``"sim_error"`` (a message) when MuJoCo went unstable: the episode
then ends as truncated with reward 0 and the last valid observation.

Randomness: every episode draws its scene, start pixel, goal, depth noise and the per-move transition
and observation noise from streams spawned off the env's ``np_random``, so the same seed gives the same
episode bit for bit. Transition noise acts per pixel move (as :class:`tactile_bayes.ShiftTransition`
models it): with probability ``transition_noise`` a move goes in one of the three other directions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import torch
from gymnasium import spaces

from tactile_bayes import DegenerateLikelihoodError
from tactile_bayes.actions import ACTION_NAMES, MOVE_DELTAS, NUM_MOVES
from tactile_bayes.checks import check_int, check_prob, check_sigma

from . import sim
from .depth_noise import check_depth_noise, preprocess
from .filters import filter_threads, reset_rows, resolve_filter
from .render import render_frame
from .scene import PRESETS, Scene, check_scene_arg, sample_scene

MOVES_PER_ACTION = 5
# "walk" (not registered with gymnasium) has no goal: reward 0, an episode ends only when the gripper
# leaves the image or after max_steps; data collection for filter training runs it.
TASKS = ("localization", "navigation", "walk")
LOCALIZATION_EPSILON = 1
NAVIGATION_EPSILON = 3
_DELTAS = np.array(MOVE_DELTAS, dtype=np.int64)  # (4, 2) (d_row, d_col)
# the three directions other than a, in a fixed order: a noisy move picks one uniformly
_OTHERS = np.array([[b for b in range(NUM_MOVES) if b != a] for a in range(NUM_MOVES)], dtype=np.int64)
_MAX_START_TRIES = 1000
# Readings saturate at +-TACTILE_LIMIT rad/s, like a real encoder's velocity estimate; the largest seen
# in the presets is ~15 rad/s (a finger snapping back off an edge), so only blow-ups are clipped.
TACTILE_LIMIT = 50.0


def filter_device(filt) -> torch.device:
    """Where the filter computes: its ``device`` attribute, else its observation model's parameters', else CPU.

    Depth images, readings and actions are sent there; beliefs come back to the CPU as numpy arrays.
    """
    dev = getattr(filt, "device", None)
    if dev is not None:
        return torch.device(dev)
    for model in (getattr(filt, "observation_model", None), getattr(filt, "transition", None)):
        if isinstance(model, torch.nn.Module):
            for p in model.parameters():
                return p.device
    return torch.device("cpu")


def check_action(action) -> int:
    """A single action: an integer 0..3 (NORTH, SOUTH, EAST, WEST)."""
    a = np.asarray(action)
    if a.shape != () or a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(
            f"action: expected an integer in 0..3 {ACTION_NAMES}, got {action!r} "
            f"(dtype {a.dtype}, shape {a.shape})"
        )
    if not 0 <= int(a) < NUM_MOVES:
        raise ValueError(f"action: expected an integer in 0..3 {ACTION_NAMES}, got {int(a)}")
    return int(a)


@dataclass
class _Row:
    """One environment's episode state inside a :class:`TabletopCore`."""

    model: mujoco.MjModel | None = None
    data: mujoco.MjData | None = None
    layout: sim.Layout | None = None
    signature: tuple | None = None
    scene: Scene | None = None
    depth_m: np.ndarray | None = None  # exact metric depth
    depth: np.ndarray | None = None  # observed, normalised (H, W) float32
    pixel: np.ndarray = field(default_factory=lambda: np.zeros(2, np.int64))
    goal: np.ndarray | None = None
    state: np.ndarray | None = None
    noise_rng: np.random.Generator | None = None
    steps: int = 0
    done: bool = True
    left: bool = False
    trail: list = field(default_factory=list)
    tactile: np.ndarray | None = None
    estimate: np.ndarray = field(default_factory=lambda: np.zeros(2, np.int64))
    record: dict | None = None
    frozen_belief: np.ndarray | None = None  # the last valid belief of an episode ended by a sim error


class BatchedCore:
    """What the tabletop and drawer cores share: episodes restarted row by row on one batched filter,
    per-move recording, and the beliefs handed to the agents. A subclass provides ``setup_episode``,
    ``_reset_filter``, ``step`` and the per-task observation and info."""

    def reset(self, rows: list[int], rngs: list[np.random.Generator]) -> None:
        """Start new episodes in ``rows`` and restart their beliefs on the subclass's prior (uniform on the
        tabletop, the window around the gripper for the drawer)."""
        for i, rng in zip(rows, rngs, strict=True):
            self.setup_episode(i, rng)
        with filter_threads():
            self._reset_filter(rows)
            estimates = self._estimates()
            self._beliefs = self.filter.belief.detach().cpu().numpy()
        for i in rows:
            self.rows[i].estimate = estimates[i]

    def depth_batch(self) -> torch.Tensor:
        return torch.from_numpy(np.stack([r.depth for r in self.rows])).to(self.filter_device)

    def _estimates(self) -> np.ndarray:
        return self.filter.map_estimate().cpu().numpy().astype(np.int64)

    def _append_record(self, row: _Row, path, moved, commanded, tactile, inside) -> None:
        rec = row.record
        for m in range(MOVES_PER_ACTION):
            if not inside[m + 1]:
                rec["open"] = False  # the pixel left the image: the rest of the episode is not recorded
                return
            rec["pixels"].append(path[m + 1].copy())
            rec["actions"].append(int(commanded[m]))
            rec["moved"].append(int(moved[m]))
            rec["tactile"].append(tactile[m].copy())

    def beliefs(self) -> np.ndarray:
        """``(B, H, W)`` float32 beliefs after the last reset or step."""
        return self._beliefs

    def batch_observation(self) -> dict[str, np.ndarray]:
        """Every row's :meth:`observation` stacked on a leading batch axis (same keys, order and values),
        built as whole arrays instead of one dict per row."""
        beliefs = np.array(self._beliefs, dtype=np.float32)
        for i, r in enumerate(self.rows):
            if r.frozen_belief is not None:
                beliefs[i] = r.frozen_belief
        obs = {
            "depth": np.stack([r.depth for r in self.rows]),
            "belief": beliefs,
            "tactile": np.stack([r.tactile for r in self.rows]),
        }
        if self.task == "navigation":
            b, n = self.num_envs, self.image_size
            goal = np.zeros((b, n, n), np.float32)
            g = np.stack([r.goal for r in self.rows])
            goal[np.arange(b), g[:, 0], g[:, 1]] = 1.0
            obs["goal"] = goal
        return obs

    def episode_record(self, i: int) -> dict[str, np.ndarray]:
        """Row ``i``'s per-move data (see :meth:`CoreEnv.episode_record`)."""
        if not self.record:
            raise RuntimeError("episode_record: make the environment with record=True")
        row = self.rows[i]
        if row.record is None:
            raise RuntimeError("episode_record: no episode yet; call reset() first")
        rec = row.record
        t = len(rec["actions"])
        return {
            "depth": row.depth.copy(),
            "pixels": np.array(rec["pixels"], dtype=np.int16).reshape(t + 1, 2),
            "actions": np.array(rec["actions"], dtype=np.int8).reshape(t),
            "moved": np.array(rec["moved"], dtype=np.int8).reshape(t),
            "tactile": np.array(rec["tactile"], dtype=np.float32).reshape(t, self.tau, 2),
        }

    def close(self) -> None:
        self.stepper.close()


class TabletopCore(BatchedCore):
    """The batched simulator behind both the single and the vector environments.

    ``num_envs`` rows share one batched filter (``B = num_envs``) and advance their physics in one
    ``mujoco.rollout`` call per action. A single environment is a core with one row, so the two agree
    by construction (and ``tests/test_envs_vector.py`` checks it).
    """

    def __init__(
        self,
        *,
        num_envs: int,
        task: str,
        scene="uncluttered",
        filter=None,
        transition_noise: float = 0.0,
        observation_noise: float = 0.0,
        depth_noise=None,
        image_size: int = 64,
        tau: int = 16,
        max_steps: int = 32,
        record: bool = False,
        nthread: int = 0,
    ):
        if task not in TASKS:
            raise ValueError(f"task: expected one of {TASKS}, got {task!r}")
        self.task = task
        self.num_envs = check_int(num_envs, "num_envs", 1)
        self.scene_arg = check_scene_arg(scene)
        self.transition_noise = check_prob(transition_noise, "transition_noise")
        self.observation_noise = check_sigma(observation_noise, "observation_noise")
        self.depth_noise = check_depth_noise(depth_noise)
        self.image_size = check_int(image_size, "image_size", 8, 256)
        self.tau = check_int(tau, "tau", 1, 256)
        self.max_steps = check_int(max_steps, "max_steps", 1)
        if not isinstance(record, bool):
            raise TypeError(f"record: expected a bool, got {type(record).__name__}")
        self.record = record
        self.camera = sim.Camera(self.image_size)
        self.substeps = sim.substeps_per_move(self.tau)
        self.sample_every = self.substeps // self.tau
        self.pitch = self.camera.pitch(sim.HAND_HEIGHT)
        self._fixed_model = None
        self._layouts: dict[tuple, sim.Layout] = {}
        if isinstance(self.scene_arg, Scene):
            self._fixed_model = sim.compile_spec(sim.scene_spec(self.scene_arg, self.camera))
        self.rows = [_Row() for _ in range(self.num_envs)]
        self.stepper = sim.Stepper(nthread=nthread)
        self.finger_geometry = self._finger_geometry()
        self.filter = resolve_filter(
            filter, batch_size=self.num_envs, transition_noise=self.transition_noise, env_info=self.env_info()
        )
        self._filter_ready = False
        self._beliefs: np.ndarray | None = None
        self.filter_device = filter_device(self.filter)

    # -- static information ---------------------------------------------------------------------------
    def _finger_geometry(self) -> dict[str, Any]:
        n = self.image_size
        rr, cc = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        hand = self.camera.pixel_to_world(np.stack([rr.ravel(), cc.ravel()], axis=1), sim.HAND_HEIGHT)
        tips = []
        for i in range(2):
            p = hand + sim.PIVOT_OFFSETS[i] + np.array([0.0, 0.0, -sim.FINGER_LENGTH])
            tips.append(self.camera.world_to_pixel(p))
        tip_pixels = np.stack(tips, axis=1).reshape(n, n, 2, 2)
        centre = np.array([[self.camera.principal, self.camera.principal]])
        hand_c = self.camera.pixel_to_world(centre, sim.HAND_HEIGHT)[0]
        offsets = np.stack(
            [
                self.camera.world_to_pixel(hand_c + sim.PIVOT_OFFSETS[i] - [0, 0, sim.FINGER_LENGTH])[0]
                - centre[0]
                for i in range(2)
            ]
        )
        return {
            "tip_offsets_px": offsets,  # (2, 2) (d_row, d_col) of each fingertip at the image centre
            "tip_pixels": tip_pixels,  # (H, W, 2, 2): fingertip (row, col) for the hand at each pixel
            "tip_radius_px": sim.TIP_RADIUS / self.camera.pitch(sim.TIP_HEIGHT),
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

    def env_info(self) -> dict[str, Any]:
        """What a filter factory may need to know about the environment."""
        return {
            "image_size": self.image_size,
            "tau": self.tau,
            "moves_per_action": MOVES_PER_ACTION,
            "substeps_per_move": self.substeps,
            "timestep": sim.TIMESTEP,
            "intrinsic_matrix": self.camera.intrinsic_matrix,
            "extrinsic_matrix": self.camera.extrinsic_matrix,
            "camera_height": sim.CAMERA_HEIGHT,
            "depth_max_height": sim.DEPTH_MAX_HEIGHT,
            "pixel_pitch_m": self.pitch,
            "finger_geometry": self.finger_geometry,
        }

    # -- episodes -----------------------------------------------------------------------------------------
    def _new_model(self, row: _Row, scene_rng: np.random.Generator) -> None:
        if self._fixed_model is not None:
            if row.model is None:
                self._attach(row, self._fixed_model)
            row.scene = self.scene_arg
            return
        scene = sample_scene(self.scene_arg, scene_rng)
        row.scene = scene
        if self.scene_arg == "mesh":
            if row.model is None:
                self._attach(row, sim.mesh_library_model(self.image_size))
            sim.place_library_meshes(row.model, scene)
        else:
            # primitives: a fresh model per episode is cheap (well under a millisecond to compile) and
            # leaves no derived quantity (bounding volumes, rbound) to update by hand
            self._attach(row, sim.compile_spec(sim.scene_spec(scene, self.camera)))

    def _attach(self, row: _Row, model: mujoco.MjModel) -> None:
        sig = sim.size_signature(model)
        if row.data is not None and row.signature == sig:
            # same sizes as the last episode's model: its MjData fits (as rollout's thread datas do)
            mujoco.mj_resetData(model, row.data)
        else:
            row.data = mujoco.MjData(model)
        if sig not in self._layouts:  # every model of a preset is built in the same order
            self._layouts[sig] = sim.layout(model)
        row.model, row.layout, row.signature = model, self._layouts[sig], sig

    def setup_episode(self, i: int, rng: np.random.Generator) -> None:
        """Draw and build episode ``i``'s scene, depth image, start and goal from ``rng`` (no filter reset)."""
        row = self.rows[i]
        seeds = rng.integers(0, 2**63 - 1, size=4)
        scene_rng, depth_rng, place_rng = (np.random.default_rng(int(s)) for s in seeds[:3])
        row.noise_rng = np.random.default_rng(int(seeds[3]))
        self._new_model(row, scene_rng)
        m, d, lay = row.model, row.data, row.layout
        depth_m = sim.capture_depth(m, d, lay, self.image_size)
        row.depth_m = depth_m
        observed = depth_m
        if self.depth_noise is not None:
            raw = self.depth_noise.corrupt(depth_m, depth_rng)
            observed = preprocess(raw, self.depth_noise, fill_depth=sim.CAMERA_HEIGHT)
        row.depth = sim.normalise_depth(observed).astype(np.float32)
        n = self.image_size
        for _ in range(_MAX_START_TRIES):
            start = place_rng.integers(0, n, size=2)
            sim.set_hand(m, d, lay, self.camera.pixel_to_world(start[None], sim.HAND_HEIGHT)[0])
            if not sim.fingers_touch_objects(m, d, lay):
                break
        else:
            raise RuntimeError(
                f"no start pixel with both fingers in free space after {_MAX_START_TRIES} draws: the scene "
                "covers (almost) the whole table"
            )
        row.pixel = start.astype(np.int64)
        row.state = sim.get_state(m, d, lay)
        row.goal = None
        if self.task == "navigation":
            # Uniform over the goals the hand can reach without transition noise: pixels within L1 <=
            # NAVIGATION_EPSILON of a cell start + 5k inside the image. A uniform pixel would be 2 off that
            # lattice in both row and column 4 times in 25, out of reach of any policy.
            axis = np.arange(n)
            d_row, d_col = (
                np.abs(axis[:, None] - axis[None, int(s) % MOVES_PER_ACTION :: MOVES_PER_ACTION]).min(axis=1)
                for s in start
            )
            reachable = np.flatnonzero(d_row[:, None] + d_col[None, :] <= NAVIGATION_EPSILON)
            row.goal = np.array(divmod(int(place_rng.choice(reachable)), n), dtype=np.int64)
        row.steps = 0
        row.done = False
        row.left = False
        row.trail = [row.pixel.copy()]
        row.tactile = np.zeros((MOVES_PER_ACTION, self.tau, 2), np.float32)
        row.record = None
        row.frozen_belief = None
        if self.record:
            row.record = {
                "pixels": [row.pixel.copy()],
                "actions": [],
                "moved": [],
                "tactile": [],
                "open": True,
            }

    def _reset_filter(self, rows: list[int]) -> None:
        if not self._filter_ready or len(rows) == self.num_envs:
            if any(r.depth is None for r in self.rows):  # rows never started cannot be part of the batch
                missing = [i for i, r in enumerate(self.rows) if r.depth is None]
                raise RuntimeError(f"rows {missing} were never reset; reset every environment first")
            self.filter.reset(self.depth_batch())
            self._filter_ready = True
        else:
            reset_rows(self.filter, rows, self.depth_batch())

    # -- stepping -----------------------------------------------------------------------------------------
    def step(self, actions: np.ndarray, active: list[int], resetting: list[int] = (), reset_rngs=()) -> dict:
        """Advance ``active`` rows by one action each; start new episodes in ``resetting`` rows.

        Args:
            actions: ``(num_envs,)`` ints; only the active rows' entries are used.
            active: rows that take their action. Rows in neither list keep their state (their filter rows
                still see a zero reading, since the filter is batched, and their outputs are not used).
            resetting: rows whose new episode starts now (their filter rows are restarted after the
                batched update, so the update does not touch their fresh belief).

        Returns:
            dict of per-row arrays: reward, terminated, truncated and a list of info dicts.
        """
        b = self.num_envs
        for i, rng in zip(resetting, reset_rngs, strict=True):
            self.setup_episode(i, rng)
        for i in active:
            if self.rows[i].done:
                raise RuntimeError(f"environment {i}: the episode has ended; call reset() before step()")
        n_act = len(active)
        commanded = np.zeros((b, MOVES_PER_ACTION), np.int64)
        tactile = np.zeros((b, MOVES_PER_ACTION, self.tau, 2), np.float32)
        errors: dict[int, str] = {}
        track = np.zeros(b)
        paths = {}
        if n_act:
            k = self.substeps
            path = np.zeros((n_act, MOVES_PER_ACTION + 1, 2), np.int64)
            moved = np.zeros((n_act, MOVES_PER_ACTION), np.int64)
            for j, i in enumerate(active):
                row = self.rows[i]
                a = int(actions[i])
                commanded[i] = a
                u = row.noise_rng.random(MOVES_PER_ACTION)
                alt = row.noise_rng.integers(0, NUM_MOVES - 1, size=MOVES_PER_ACTION)
                moved[j] = np.where(u < self.transition_noise, _OTHERS[a][alt], a)
                path[j, 0] = row.pixel
                path[j, 1:] = row.pixel + np.cumsum(_DELTAS[moved[j]], axis=0)
            world = self._pixel_to_world_plane(path)  # (n, 6, 2) metres
            frac = (np.arange(1, k + 1) / k)[None, None, :, None]
            seg = (world[:, 1:] - world[:, :-1])[:, :, None, :]  # (n, 5, 1, 2)
            vel = seg / (k * sim.TIMESTEP)
            target = world[:, :-1, None, :] + frac * seg + sim.WELD_LEAD * vel  # (n, 5, k, 2)
            mocap = np.empty((n_act, MOVES_PER_ACTION * k, 3))
            mocap[..., :2] = target.reshape(n_act, -1, 2)
            mocap[..., 2] = sim.HAND_HEIGHT
            states0 = np.stack([self.rows[i].state for i in active])
            out = self.stepper.run(
                [self.rows[i].model for i in active], states0, mocap, [self.rows[i].signature for i in active]
            )
            lay = self.rows[active[0]].layout
            qv_idx = [lay.state_qvel(dof) for dof in lay.finger_dof]
            sample_idx = (
                np.arange(MOVES_PER_ACTION)[:, None] * k
                + (np.arange(self.tau)[None, :] + 1) * self.sample_every
                - 1
            )
            # one fancy index straight to (n, 5, tau, 2), not through a (n, 5, tau, nstate) copy
            readings = out[:, sample_idx[:, :, None], np.asarray(qv_idx)]
            hq = lay.state_qpos(lay.hand_qpos)
            commanded_path = (world[:, :-1, None, :] + frac * seg).reshape(n_act, -1, 2)  # (n, 5k, 2)
            err = np.linalg.norm(out[:, :, hq : hq + 2] - commanded_path, axis=-1)  # every physics step
            err_px = np.where(np.isfinite(err), err, np.inf).max(axis=1) / self.pitch
            expected_t = states0[:, :1] + np.arange(1, MOVES_PER_ACTION * k + 1)[None] * sim.TIMESTEP
            finite = np.isfinite(out).all(axis=(1, 2))
            time_jump = np.abs(out[:, :, 0] - expected_t).max(axis=1)
            for j, i in enumerate(active):
                row = self.rows[i]
                msg = None
                if not finite[j]:
                    msg = "MuJoCo state became non-finite (NaN/inf)"
                elif time_jump[j] > 0.5 * sim.TIMESTEP:
                    msg = "MuJoCo reset the simulation after an instability warning (bad qpos/qvel/qacc)"
                elif err_px[j] > sim.MAX_TRACKING_ERROR_PX:
                    msg = f"the hand left its commanded path by {err_px[j]:.2f} px (limit {sim.MAX_TRACKING_ERROR_PX})"
                if msg is not None:
                    errors[i] = msg
                    continue
                r = readings[j].astype(np.float32)
                if self.observation_noise > 0:
                    r = r + row.noise_rng.normal(0.0, self.observation_noise, size=r.shape).astype(np.float32)
                tactile[i] = np.clip(r, -TACTILE_LIMIT, TACTILE_LIMIT)
                track[i] = err_px[j]
                row.state = out[j, -1].copy()
                paths[i] = (path[j], moved[j])

        for i in errors:
            self.rows[i].frozen_belief = self._beliefs[i].copy()
        filter_error = None
        obs_t = torch.from_numpy(tactile).to(self.filter_device)
        act_t = torch.from_numpy(commanded).to(self.filter_device)
        with filter_threads():
            try:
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
            info: dict[str, Any] = {}
            if i in errors:
                truncated[i] = True
                info["sim_error"] = errors[i]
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
                if row.left:
                    terminated[i] = True
                else:
                    success = self._success(row)
                    rewards[i] = float(success)
                    terminated[i] = success
                if not terminated[i] and row.steps >= self.max_steps:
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

    def _pixel_to_world_plane(self, pixels: np.ndarray) -> np.ndarray:
        """``(..., 2)`` (row, col) -> ``(..., 2)`` (x, y) on the hand's plane (the camera looks straight down,
        so the map is affine: ``x = (col - c) p``, ``y = -(row - c) p`` with ``p`` the pixel pitch there)."""
        c = self.camera.principal
        return np.stack([(pixels[..., 1] - c) * self.pitch, -(pixels[..., 0] - c) * self.pitch], axis=-1)

    def _success(self, row: _Row) -> bool:
        if self.task == "walk":
            return False
        if self.task == "localization":
            return int(np.abs(row.pixel - row.estimate).sum()) <= LOCALIZATION_EPSILON
        return int(np.abs(row.pixel - row.goal).sum()) <= NAVIGATION_EPSILON

    # -- outputs ------------------------------------------------------------------------------------------
    def info(self, i: int) -> dict[str, Any]:
        row = self.rows[i]
        info = {
            "pixel": row.pixel.copy(),
            "estimate": row.estimate.copy(),
            "is_success": (not row.left) and bool(self._success(row)),
        }
        if self.task == "navigation":
            info["goal"] = row.goal.copy()
        return info

    def observation(self, i: int, belief: np.ndarray | None = None) -> dict[str, np.ndarray]:
        row = self.rows[i]
        if belief is None:
            belief = row.frozen_belief
        if belief is None:
            belief = self._beliefs[i]
        obs = {
            "depth": row.depth.copy(),
            "belief": np.array(belief, dtype=np.float32),
            "tactile": row.tactile.copy(),
        }
        if self.task == "navigation":
            goal = np.zeros((self.image_size, self.image_size), np.float32)
            goal[row.goal[0], row.goal[1]] = 1.0
            obs["goal"] = goal
        return obs

    def frame(self, i: int, scale: int = 4) -> np.ndarray:
        row = self.rows[i]
        if row.depth is None:
            raise RuntimeError("render: call reset() first")
        belief = row.frozen_belief if row.frozen_belief is not None else self._beliefs[i]
        return render_frame(row.depth, belief, row.trail, row.pixel, row.estimate, row.goal, scale=scale)

    def observation_space(self) -> spaces.Dict:
        n = self.image_size
        sp = {
            "depth": spaces.Box(0.0, 1.0, (n, n), np.float32),
            "belief": spaces.Box(0.0, 1.0, (n, n), np.float32),
            "tactile": spaces.Box(-TACTILE_LIMIT, TACTILE_LIMIT, (MOVES_PER_ACTION, self.tau, 2), np.float32),
        }
        if self.task == "navigation":
            sp["goal"] = spaces.Box(0.0, 1.0, (n, n), np.float32)
        return spaces.Dict(sp)


class CoreEnv(gym.Env):
    """A single gymnasium environment over row 0 of a batched core (:class:`TabletopCore` or the drawer's).

    One implementation of the gymnasium API and of the camera accessors, shared by the tabletop and
    drawer environments; a subclass builds ``self._core`` and its action space via :meth:`_attach_core`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def _attach_core(self, core, num_actions: int, render_mode: str | None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self._core = core
        self.observation_space = core.observation_space()
        self.action_space = spaces.Discrete(num_actions)
        self._started = False

    def _check_action(self, action) -> int:
        return check_action(action)

    # -- gymnasium API ----------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if options:
            raise ValueError(f"reset: options are not supported, got {sorted(options)}")
        super().reset(seed=seed)
        self._core.reset([0], [self.np_random])
        self._started = True
        return self._core.observation(0), self._core.info(0)

    def step(self, action):
        if not self._started:
            raise RuntimeError("step: call reset() before step()")
        a = self._check_action(action)
        out = self._core.step(np.array([a]), active=[0])
        return (
            self._core.observation(0),
            float(out["reward"][0]),
            bool(out["terminated"][0]),
            bool(out["truncated"][0]),
            out["infos"][0],
        )

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render: the environment was made without render_mode='rgb_array'")
            return None
        return self._core.frame(0)

    def close(self):
        self._core.close()

    # -- the camera and the world -------------------------------------------------------------------------
    @property
    def camera(self):
        return self._core.camera

    @property
    def intrinsic_matrix(self) -> np.ndarray:
        """``(3, 3)`` ``M_int`` of the depth camera."""
        return self._core.camera.intrinsic_matrix

    @property
    def extrinsic_matrix(self) -> np.ndarray:
        """``(3, 4)`` ``M_ext = [R | t]``, world -> camera."""
        return self._core.camera.extrinsic_matrix

    def world_to_pixel(self, points) -> np.ndarray:
        """``(N, 3)`` world points -> ``(N, 2)`` float ``(row, col)`` (``p ~ M_int M_ext P_w``); pixel centres
        are integers."""
        return self._core.camera.world_to_pixel(points)

    def filter_env_info(self) -> dict[str, Any]:
        return self._core.env_info()

    @property
    def filter(self):
        """The ``tactile_bayes.Filter`` this environment steps (batch size 1)."""
        return self._core.filter

    @property
    def model(self) -> mujoco.MjModel:
        return self._core.rows[0].model

    def sim_state(self) -> np.ndarray:
        """The current FULLPHYSICS state vector (time, qpos, qvel, ...)."""
        return self._core.rows[0].state.copy()

    @property
    def depth_metric(self) -> np.ndarray:
        """``(H, W)`` exact depth in metres along the optical axis (before any depth noise)."""
        return self._core.rows[0].depth_m

    def episode_record(self) -> dict[str, np.ndarray]:
        """The current episode's per-move data (``record=True``): ``depth`` (H, W) float32, ``pixels``
        (T + 1, 2) int16 (true pixel before the first move and after each move), ``actions`` (T,) int8
        (commanded), ``moved`` (T,) int8 (actual), ``tactile`` (T, tau, 2) float32. Recording stops at a
        move that leaves the image."""
        return self._core.episode_record(0)


class TabletopEnv(CoreEnv):
    """One tabletop environment (see the module docstring). Use the registered ids via ``gym.make``.

    Args:
        scene: ``"uncluttered"``, ``"cluttered"``, ``"mesh"`` (resampled every episode) or an
            :class:`envs.Scene` (fixed; the start pixel, goal and noise are still drawn per episode).
        filter: a registered name (``envs.available_filters()``), a ``tactile_bayes.Filter`` (reset with
            batch size 1), a factory ``callable(batch_size) -> Filter``, or None for the default
            (``envs.filters.default_filter_name()``).
        transition_noise: probability that a pixel move goes in another direction than commanded.
        observation_noise: standard deviation of Gaussian noise added to every tactile reading (rad/s).
        depth_noise: None (exact depth), True, a scale factor, a dict or an :class:`envs.DepthNoise`.
        image_size: depth image and belief size (square); the view always spans 0.64 m of table, so a
            pixel (and a pixel move) is ``0.64 / image_size`` m at the table.
        tau: samples per pixel move and finger. A pixel move takes ``sim.substeps_per_move(tau)`` physics
            steps of 4 ms (16 for tau = 16 or 8; 20 for tau = 5): one sample every ``steps / tau`` steps.
        max_steps: actions before truncation.
        render_mode: None or ``"rgb_array"``.
        record: keep the episode's per-move data for :meth:`episode_record`.
    """

    task = "localization"

    def __init__(
        self,
        scene="uncluttered",
        filter=None,
        transition_noise: float = 0.0,
        observation_noise: float = 0.0,
        depth_noise=None,
        image_size: int = 64,
        tau: int = 16,
        max_steps: int = 32,
        render_mode: str | None = None,
        record: bool = False,
    ):
        core = TabletopCore(
            num_envs=1,
            task=self.task,
            scene=scene,
            filter=filter,
            transition_noise=transition_noise,
            observation_noise=observation_noise,
            depth_noise=depth_noise,
            image_size=image_size,
            tau=tau,
            max_steps=max_steps,
            record=record,
        )
        self._attach_core(core, NUM_MOVES, render_mode)

    # -- tabletop specifics ------------------------------------------------------------------------------
    def pixel_to_world(self, pixels, height: float = sim.HAND_HEIGHT) -> np.ndarray:
        """``(N, 2)`` ``(row, col)`` -> ``(N, 3)`` world points on the plane ``z = height`` (default: the hand's)."""
        return self._core.camera.pixel_to_world(pixels, height)

    @property
    def finger_geometry(self) -> dict[str, Any]:
        """Fingertips relative to the hand's pixel: ``tip_offsets_px`` (2, 2) at the image centre,
        ``tip_pixels`` (H, W, 2, 2) everywhere (the perspective view shifts them slightly off-centre),
        ``tip_radius_px``, ``tip_height_m`` / ``tip_height_norm`` (normalised-depth units), and more."""
        return self._core.finger_geometry

    @property
    def data(self) -> mujoco.MjData:
        """The episode's MjData as set up at reset (stepping runs in rollout threads; see :meth:`sim_state`)."""
        return self._core.rows[0].data

    @property
    def scene(self) -> Scene:
        """The current episode's scene."""
        return self._core.rows[0].scene

    @property
    def presets(self) -> dict[str, int]:
        return dict(PRESETS)


class TactileLocalizationEnv(TabletopEnv):
    """``TactileLocalization-v0``: reward 1 when ``|s - argmax belief|_1 <= 1``."""

    task = "localization"


class TactileNavigationEnv(TabletopEnv):
    """``TactileNavigation-v0``: reach a goal pixel drawn uniformly at reset, ``|s - g|_1 <= 3``."""

    task = "navigation"
