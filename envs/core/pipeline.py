"""The one batched per-action pipeline every task runs, and the hooks a task supplies to it.

A :class:`Core` holds ``num_envs`` rows (episodes) of one task, one batched belief filter (``B =
num_envs``) and one :class:`~envs.sim.tabletop.Stepper`. :meth:`Core.step` advances the active rows by
one action each:

1. validate the actions (the env wrappers, once per call: :func:`check_action`, :func:`check_actions`);
2. plan the five one-pixel moves (transition noise) and the hand's mocap path (:func:`move_targets`);
3. one ``mujoco.rollout`` for all moving rows (a task's extra actions, e.g. the drawer's GRASP, run in
   one rollout of their own, through the task's hook);
4. slice the finger readings out of the rollout states (:func:`reading_indices`), add observation noise;
5. the sim-failure checks (:func:`rollout_failures`);
6. the batched belief update of the rows that moved, and only of those: every other row's belief is
   left exactly as it is (:func:`envs.core.filters.step_beliefs`);
7. reward, termination and info, from the task's hooks.

A task is a :class:`Task` subclass: scene and model setup, the pixel <-> plane map, the mocap controls,
extra actions, the prior, success and info. ``envs/tasks/`` holds the three shipped ones; a new task is
one more module of hooks, registered with :func:`envs.register_task`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import mujoco
import numpy as np
import torch
from gymnasium import spaces

from tactile_bayes import DegenerateLikelihoodError
from tactile_bayes.actions import ACTION_NAMES, MOVE_DELTAS, NUM_MOVES
from tactile_bayes.checks import check_int, check_prob, check_sigma

from ..depth_noise import check_depth_noise
from ..sim import tabletop as sim
from ..sim.render import render_frame
from .filters import (
    DEFAULT_PREFERENCE,
    filter_threads,
    masks_rows,
    reset_rows,
    resolve_filter,
    set_belief_boundary,
    step_beliefs,
)

MOVES_PER_ACTION = 5
# Readings saturate at +-TACTILE_LIMIT rad/s, like a real encoder's velocity estimate; the largest seen
# in the presets is ~15 rad/s (a finger snapping back off an edge), so only blow-ups are clipped.
TACTILE_LIMIT = 50.0
DELTAS = np.array(MOVE_DELTAS, dtype=np.int64)  # (4, 2) (d_row, d_col)
# the three directions other than a, in a fixed order: a noisy move picks one uniformly
OTHER_MOVES = np.array([[b for b in range(NUM_MOVES) if b != a] for a in range(NUM_MOVES)], dtype=np.int64)


# ---------------------------------------------------------------------------------------------------
# Helpers shared by the pipeline, the tasks and the oracle


def check_action(action, num_actions: int = NUM_MOVES, names: tuple[str, ...] = ACTION_NAMES) -> int:
    """A single action: an integer in ``0..num_actions - 1`` (``names`` says what they are)."""
    a = np.asarray(action)
    if a.shape != () or a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(
            f"action: expected an integer in 0..{num_actions - 1} {names}, got {action!r} "
            f"(dtype {a.dtype}, shape {a.shape})"
        )
    if not 0 <= int(a) < num_actions:
        raise ValueError(f"action: expected an integer in 0..{num_actions - 1} {names}, got {int(a)}")
    return int(a)


def check_actions(
    actions, num_envs: int, num_actions: int, names: tuple[str, ...] = ACTION_NAMES
) -> np.ndarray:
    """A batch of actions: ``(num_envs,)`` integers in ``0..num_actions - 1``, as int64."""
    a = np.asarray(actions)
    if a.shape != (num_envs,) or a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(
            f"actions: expected {num_envs} integers in 0..{num_actions - 1} (shape ({num_envs},)), "
            f"got dtype {a.dtype}, shape {a.shape}"
        )
    if ((a < 0) | (a >= num_actions)).any():
        raise ValueError(f"actions: expected values in 0..{num_actions - 1} {names}, got {a.tolist()}")
    return a.astype(np.int64)


def move_targets(world: np.ndarray, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """The hand's path through pixel moves at constant velocity, one point per physics step.

    Args:
        world: ``(..., M + 1, 2)`` the path's pixel centres on the hand's plane (metres, the task's
            :meth:`Task.plane`).
        substeps: physics steps per one-pixel move.

    Returns:
        ``(commanded, target)``, each ``(..., M, substeps, 2)``: where the hand should be after each
        step, and the mocap target that gets it there (the path plus the weld's velocity feed-forward,
        ``WELD_LEAD * velocity``, which cancels the weld's lag).
    """
    k = substeps
    frac = (np.arange(1, k + 1) / k)[:, None]
    seg = (world[..., 1:, :] - world[..., :-1, :])[..., None, :]  # (..., M, 1, 2)
    vel = seg / (k * sim.TIMESTEP)
    commanded = world[..., :-1, None, :] + frac * seg
    return commanded, commanded + sim.WELD_LEAD * vel


def reading_indices(substeps: int, tau: int, moves: int = MOVES_PER_ACTION) -> np.ndarray:
    """``(moves, tau)`` rollout step indices of the ``tau`` samples of each move (the last step of each
    of ``tau`` equal slices of the move)."""
    every = substeps // tau
    return np.arange(moves)[:, None] * substeps + (np.arange(tau)[None, :] + 1) * every - 1


def rollout_failures(out: np.ndarray, t0: np.ndarray, err_px: np.ndarray, limit: float) -> list[str | None]:
    """Per row of a rollout ``out`` ``(n, nstep, nstate)`` started at times ``t0`` ``(n,)``: why it is not
    to be trusted (non-finite state, MuJoCo's reset after an instability warning, the hand further
    than ``limit`` pixels off its path, ``err_px`` ``(n,)``), or None."""
    finite = np.isfinite(out).all(axis=(1, 2))
    expected = t0[:, None] + np.arange(1, out.shape[1] + 1)[None] * sim.TIMESTEP
    time_jump = np.abs(out[:, :, 0] - expected).max(axis=1)
    msgs: list[str | None] = [None] * out.shape[0]
    for j in np.flatnonzero(~finite | (time_jump > 0.5 * sim.TIMESTEP) | (err_px > limit)):
        if not finite[j]:
            msgs[j] = "MuJoCo state became non-finite (NaN/inf)"
        elif time_jump[j] > 0.5 * sim.TIMESTEP:
            msgs[j] = "MuJoCo reset the simulation after an instability warning (bad qpos/qvel/qacc)"
        else:
            msgs[j] = f"the hand left its commanded path by {err_px[j]:.2f} px (limit {limit})"
    return msgs


def max_error_px(err: np.ndarray, pitch: float) -> np.ndarray:
    """``(n, nstep)`` distances (metres) -> ``(n,)`` the largest in pixels, non-finite counted as inf."""
    return np.where(np.isfinite(err), err, np.inf).max(axis=1) / pitch


# ---------------------------------------------------------------------------------------------------
# Episodes and task hooks


@dataclass(eq=False)
class Row:
    """One environment's episode inside a :class:`Core`. Tasks add their own attributes in
    :meth:`Task.setup_episode` (the tabletop's ``scene`` and ``goal``, the drawer's ``handle`` ...)."""

    model: mujoco.MjModel | None = None
    data: mujoco.MjData | None = None
    layout: Any = None  # the task's model layout
    base: sim.Layout | None = None  # the hand's and fingers' indices (the task layout's, or itself)
    signature: tuple | None = None
    depth_m: np.ndarray | None = None  # exact metric depth
    depth: np.ndarray | None = None  # observed, normalised (H, W) float32
    prior: np.ndarray | None = None  # (H, W) unnormalised initial belief, None for uniform
    pixel: np.ndarray = field(default_factory=lambda: np.zeros(2, np.int64))
    state: np.ndarray | None = None
    noise_rng: np.random.Generator | None = None
    steps: int = 0
    done: bool = True
    left: bool = False
    ended: tuple[bool, bool] = (False, False)  # (terminated, truncated) of the step that ended the episode
    trail: list = field(default_factory=list)
    tactile: np.ndarray | None = None
    estimate: np.ndarray = field(default_factory=lambda: np.zeros(2, np.int64))
    record: dict | None = None


class Task:
    """The hooks of a task. Subclass it, set the class attributes, override what differs.

    The pipeline calls, per core: ``__init__(**task_kwargs)`` (validate the task's own arguments) and
    :meth:`configure` (once the core's image size and tau are known); per episode :meth:`setup_episode`;
    per action :meth:`plane`, :meth:`move_controls` and :meth:`tracking_error` for the moves, the hook
    named in :attr:`extra_actions` for the others, then :meth:`after_move` / :meth:`outcome`,
    :meth:`step_info`; for the outputs :meth:`is_success`, :meth:`info`, :meth:`observation_extra`.
    """

    name: ClassVar[str] = ""
    action_names: ClassVar[tuple[str, ...]] = ACTION_NAMES  # moves first; extra actions after them
    extra_actions: ClassVar[dict[int, str]] = {}  # action -> name of the method that runs it
    default_max_steps: ClassVar[int] = 32
    min_image_size: ClassVar[int] = 8
    filter_preference: ClassVar[tuple[str, ...]] = DEFAULT_PREFERENCE
    control_spec: ClassVar[int] = int(mujoco.mjtState.mjSTATE_MOCAP_POS)
    walk: bool = False  # moves only, reward 0, no success: random walks for filter data

    @property
    def num_actions(self) -> int:
        return NUM_MOVES if self.walk else len(self.action_names)

    def configure(self, core: Core) -> None:
        """Build what depends on the core's settings: at least ``self.camera`` and ``self.pitch``
        (metres per pixel at the hand's plane)."""
        raise NotImplementedError

    def oracle_actions(self, row: Row) -> list[int]:
        """The task's scripted reference plan for ``row``'s episode from its current state (it reads the
        truth); a task without one says so."""
        raise NotImplementedError(
            f"oracle_actions: the {self.name!r} task has no scripted reference (the drawer and localisation "
            "tasks have one)"
        )

    def env_info(self, core: Core) -> dict[str, Any]:
        """What a filter factory may need to know about the environment; a task adds its camera's depth
        mapping and ``finger_geometry`` to these."""
        return {
            "image_size": core.image_size,
            "tau": core.tau,
            "moves_per_action": MOVES_PER_ACTION,
            "substeps_per_move": core.substeps,
            "timestep": sim.TIMESTEP,
            "intrinsic_matrix": self.camera.intrinsic_matrix,
            "extrinsic_matrix": self.camera.extrinsic_matrix,
        }

    def setup_episode(self, core: Core, row: Row, rng: np.random.Generator) -> None:
        """Draw and build ``row``'s episode from ``rng``: model (:meth:`Core.attach`), ``depth_m``,
        ``depth``, ``pixel``, ``state``, ``prior`` and the task's own attributes."""
        raise NotImplementedError

    def plane(self, pixels: np.ndarray) -> np.ndarray:
        """``(..., 2)`` (row, col) -> ``(..., 2)`` metres on the hand's plane (the camera faces it, so
        the map is affine)."""
        raise NotImplementedError

    def move_controls(self, core: Core, target: np.ndarray) -> np.ndarray:
        """``(n, nstep, 2)`` mocap targets on the plane -> the rollout's ``(n, nstep, ncontrol)`` controls
        (laid out as :attr:`control_spec` says)."""
        raise NotImplementedError

    def tracking_error(self, out: np.ndarray, base: sim.Layout, commanded: np.ndarray) -> np.ndarray:
        """``(n, nstep)`` metres between the hand in the rollout states ``out`` and its ``commanded`` path."""
        raise NotImplementedError

    def after_move(self, row: Row) -> None:
        """After a row's state advanced without a sim failure (e.g. read the drawer's slide)."""

    def outcome(self, row: Row) -> tuple[float, bool]:
        """``(reward, terminated)`` after a move that kept the gripper on the image."""
        return 0.0, False

    def is_success(self, row: Row) -> bool:
        return False

    def step_info(self, row: Row, action: int) -> dict[str, Any]:
        """Info entries of a step (besides :meth:`info`'s and the pipeline's)."""
        return {}

    def info(self, row: Row) -> dict[str, Any]:
        """The task's info entries after reset and every step."""
        return {}

    def observation_spaces(self, core: Core) -> dict[str, spaces.Space]:
        """Observation entries besides depth, belief and tactile."""
        return {}

    def observation_extra(self, core: Core, rows: list[Row]) -> dict[str, np.ndarray]:
        """Those entries for ``rows``, stacked on a leading axis."""
        return {}

    def render_goal(self, row: Row) -> np.ndarray | None:
        return None

    def walk_actions(self, core: Core, row: Row):
        """For the walk generator: ``pixel (2,) -> allowed actions``, built once per walk after the reset."""
        n = core.image_size
        return lambda pixel: on_image_actions(pixel, np.array([[0, n - 1], [0, n - 1]]))


def on_image_actions(pixel: np.ndarray, region: np.ndarray) -> np.ndarray:
    """Moves whose five one-pixel steps keep ``pixel`` inside ``region`` ``[[row_lo, row_hi], [col_lo, col_hi]]``."""
    end = pixel[None, :] + MOVES_PER_ACTION * DELTAS
    ok = ((end >= region[:, 0]) & (end <= region[:, 1])).all(axis=1)
    return np.flatnonzero(ok)


# ---------------------------------------------------------------------------------------------------
# The batched core


class Core:
    """``num_envs`` episodes of one task on one batched filter (see the module docstring).

    Args:
        task: the :class:`Task` (hooks) instance.
        num_envs: rows ``B``.
        filter: a registered name, a ``tactile_bayes.Filter``, a factory ``callable(batch_size)``, or None
            for the task's default.
        transition_noise, observation_noise, depth_noise, image_size, tau, max_steps, record,
            belief_boundary: the environments' arguments (see :class:`envs.core.env.TaskEnv`).
        nthread: rollout threads (0: the calling thread).
    """

    def __init__(
        self,
        task: Task,
        *,
        num_envs: int,
        filter=None,
        transition_noise: float = 0.0,
        observation_noise: float = 0.0,
        depth_noise=None,
        image_size: int = 64,
        tau: int = 16,
        max_steps: int | None = None,
        record: bool = False,
        belief_boundary: str | None = None,
        nthread: int = 0,
    ):
        self.task = task
        self.num_envs = check_int(num_envs, "num_envs", 1)
        self.transition_noise = check_prob(transition_noise, "transition_noise")
        self.observation_noise = check_sigma(observation_noise, "observation_noise")
        self.depth_noise = check_depth_noise(depth_noise)
        self.image_size = check_int(image_size, "image_size", task.min_image_size, 256)
        self.tau = check_int(tau, "tau", 1, 256)
        self.max_steps = check_int(task.default_max_steps if max_steps is None else max_steps, "max_steps", 1)
        if not isinstance(record, bool):
            raise TypeError(f"record: expected a bool, got {type(record).__name__}")
        self.record = record
        self.num_actions = task.num_actions
        self.substeps = sim.substeps_per_move(self.tau)
        self.sample_idx = reading_indices(self.substeps, self.tau)
        task.configure(self)
        self.camera, self.pitch = task.camera, task.pitch
        self.rows = [Row() for _ in range(self.num_envs)]
        self.stepper = sim.Stepper(nthread=nthread)
        self._layouts: dict[tuple, Any] = {}
        self._env_info = task.env_info(self)
        self.filter = resolve_filter(
            filter,
            batch_size=self.num_envs,
            transition_noise=self.transition_noise,
            env_info=self._env_info,
            preference=task.filter_preference,
        )
        set_belief_boundary(self.filter, belief_boundary)
        self.filter_masks = masks_rows(self.filter)
        self.filter_device = filter_device(self.filter)
        self._filter_ready = False
        self._beliefs: np.ndarray | None = None
        self._no_tactile = np.zeros((MOVES_PER_ACTION, self.tau, 2), np.float32)

    # -- static information ---------------------------------------------------------------------------
    def env_info(self) -> dict[str, Any]:
        return self._env_info

    @property
    def finger_geometry(self) -> dict[str, Any]:
        return self._env_info["finger_geometry"]

    def observation_space(self) -> spaces.Dict:
        n = self.image_size
        sp = {
            "depth": spaces.Box(0.0, 1.0, (n, n), np.float32),
            "belief": spaces.Box(0.0, 1.0, (n, n), np.float32),
            "tactile": spaces.Box(-TACTILE_LIMIT, TACTILE_LIMIT, (MOVES_PER_ACTION, self.tau, 2), np.float32),
        }
        return spaces.Dict({**sp, **self.task.observation_spaces(self)})

    # -- episodes -------------------------------------------------------------------------------------
    def attach(self, row: Row, model: mujoco.MjModel, layout_fn) -> None:
        """Give ``row`` the episode's ``model``: reuse its MjData if the sizes agree (as rollout's thread
        datas do), and the layout ``layout_fn(model)`` computed once per model size."""
        sig = sim.size_signature(model)
        if row.data is not None and row.signature == sig:
            mujoco.mj_resetData(model, row.data)
        else:
            row.data = mujoco.MjData(model)
        if sig not in self._layouts:  # every model of a task is built in the same order
            self._layouts[sig] = layout_fn(model)
        row.model, row.layout, row.signature = model, self._layouts[sig], sig
        row.base = getattr(row.layout, "base", row.layout)

    def setup_episode(self, i: int, rng: np.random.Generator) -> None:
        """Start episode ``i`` from ``rng`` (no filter reset)."""
        row = self.rows[i]
        self.task.setup_episode(self, row, rng)
        row.steps = 0
        row.done = row.left = False
        row.ended = (False, False)
        row.trail = [row.pixel.copy()]
        row.tactile = self._no_tactile.copy()
        row.record = None
        if self.record:
            row.record = {
                "pixels": [row.pixel.copy()],
                "actions": [],
                "moved": [],
                "tactile": [],
                "open": True,
            }

    def reset(self, rows: list[int], rngs: list[np.random.Generator]) -> None:
        """Start new episodes in ``rows`` and restart their beliefs on the task's prior."""
        for i, rng in zip(rows, rngs, strict=True):
            self.setup_episode(i, rng)
        with filter_threads():
            self._reset_filter(rows)
            self._refresh(list(rows))

    def _reset_filter(self, rows: list[int]) -> None:
        if not self._filter_ready or len(rows) == self.num_envs:
            missing = [i for i, r in enumerate(self.rows) if r.depth is None]
            if missing:  # rows never started cannot be part of the batch
                raise RuntimeError(f"rows {missing} were never reset; reset every environment first")
            priors = self._priors()
            if priors is None:
                self.filter.reset(self._depths())
            else:
                self.filter.reset(self._depths(), prior=priors)
            self._filter_ready = True
        else:
            reset_rows(self.filter, list(rows), self._depths(), self._priors())

    def _depths(self) -> torch.Tensor:
        return torch.from_numpy(np.stack([r.depth for r in self.rows])).to(self.filter_device)

    def _priors(self) -> torch.Tensor | None:
        if self.rows[0].prior is None:
            return None
        return torch.from_numpy(np.stack([r.prior for r in self.rows])).to(self.filter_device)

    def _refresh(self, rows: list[int]) -> None:
        """Copy the filter's beliefs and estimates of ``rows`` (just stepped or reset) to the rows."""
        if not rows:
            return
        estimates = self.filter.map_estimate().cpu().numpy().astype(np.int64)
        beliefs = self.filter.belief.detach().cpu().numpy()
        if self._beliefs is None or len(rows) == self.num_envs:
            self._beliefs = beliefs
        else:
            self._beliefs[rows] = beliefs[rows]
        for i in rows:
            self.rows[i].estimate = estimates[i]

    # -- the pipeline ---------------------------------------------------------------------------------
    def step(self, actions: np.ndarray, active: list[int], resetting: list[int] = (), reset_rngs=()) -> dict:
        """Advance ``active`` rows by one action each; start new episodes in ``resetting`` rows.

        Args:
            actions: ``(num_envs,)`` int64, already validated (:func:`check_actions`); only the active
                rows' entries are read.
            active: rows that take their action. Every other row keeps its state and its belief.
            resetting: rows whose new episode starts now.

        Returns:
            dict of per-row arrays: reward, terminated, truncated and a list of info dicts.
        """
        b, task = self.num_envs, self.task
        for i, rng in zip(resetting, reset_rngs, strict=True):
            self.setup_episode(i, rng)
        for i in active:
            if self.rows[i].done:
                raise RuntimeError(f"environment {i}: the episode has ended; call reset() before step()")
        movers = [i for i in active if actions[i] < NUM_MOVES]
        extra: dict[int, list[int]] = {}
        for i in active:
            if actions[i] >= NUM_MOVES:
                if task.walk or int(actions[i]) not in task.extra_actions:
                    a = int(actions[i])
                    what = task.action_names[a] if a < len(task.action_names) else str(a)
                    raise ValueError(
                        f"action: {what} ({a}) is not an action of the {task.name!r} task's walks"
                    )
                extra.setdefault(int(actions[i]), []).append(i)
        commanded = np.zeros((b, MOVES_PER_ACTION), np.int64)
        tactile = np.zeros((b, MOVES_PER_ACTION, self.tau, 2), np.float32)
        errors: dict[int, str] = {}
        track = np.zeros(b)
        speed = np.zeros(b)
        paths: dict[int, tuple] = {}
        if movers:
            self._run_moves(movers, actions, commanded, tactile, errors, track, paths, speed)
        for a, rows in extra.items():
            getattr(task, task.extra_actions[a])(self, rows, errors, track)

        stepped = [i for i in movers if i not in errors]
        filter_error = None
        with filter_threads():
            if stepped:
                mask = np.zeros(b, bool)
                mask[stepped] = True
                try:
                    step_beliefs(
                        self.filter,
                        torch.from_numpy(tactile).to(self.filter_device),
                        torch.from_numpy(commanded).to(self.filter_device),
                        mask,
                        self.filter_masks,
                    )
                except DegenerateLikelihoodError as err:
                    filter_error = f"the filter's update was degenerate: {err}"
            if resetting:
                self._reset_filter(list(resetting))
            self._refresh(stepped + list(resetting))

        rewards = np.zeros(b, np.float64)
        terminated = np.zeros(b, bool)
        truncated = np.zeros(b, bool)
        infos: list[dict] = [{} for _ in range(b)]
        for i in active:
            row = self.rows[i]
            row.steps += 1
            info: dict[str, Any] = task.step_info(row, int(actions[i]))
            if i in errors:
                truncated[i] = True
                info["sim_error"] = errors[i]
                # no outcome was judged (reward 0): the row still holds its last state, which right after
                # a reset may look like a success (the estimate or the goal on the start pixel)
                info["is_success"] = False
            elif i in paths:
                p, mv, inside = paths[i]
                row.tactile = tactile[i]
                row.pixel = p[-1].copy()
                row.left = not inside.all()
                row.trail.extend(p[1:].copy())
                if row.record is not None and row.record["open"]:
                    self._append_record(row, p, mv, commanded[i], tactile[i], inside)
                if row.left:
                    terminated[i] = True
                elif not task.walk:
                    rewards[i], terminated[i] = task.outcome(row)
            else:  # an extra action: the task's hook set the row's outcome
                row.tactile = self._no_tactile.copy()
                rewards[i], terminated[i] = task.outcome(row)
            if not terminated[i] and row.steps >= self.max_steps:
                truncated[i] = True
            if filter_error is not None:
                truncated[i] = True
                info["filter_error"] = filter_error
            info["max_tracking_error_px"] = float(track[i])
            info["peak_finger_speed"] = float(speed[i])
            row.done = bool(terminated[i] or truncated[i])
            row.ended = (bool(terminated[i]), bool(truncated[i]))
            infos[i] = {**self.info(i), **info}
        if filter_error is not None:  # the batched belief is undefined for every row now
            for r in self.rows:
                if not r.done:
                    r.done, r.ended = True, (False, True)
        for i in resetting:
            infos[i] = self.info(i)
        return {"reward": rewards, "terminated": terminated, "truncated": truncated, "infos": infos}

    def _run_moves(self, movers, actions, commanded, tactile, errors, track, paths, speed) -> None:
        """Plan, simulate in one rollout and read the five moves of each of ``movers``; ``speed[i]`` gets
        the largest finger speed of row ``i``'s noise-free readings (0 in free space: a contact signal)."""
        task, rows = self.task, self.rows
        n_act = len(movers)
        a = actions[movers]
        u = np.empty((n_act, MOVES_PER_ACTION))
        alt = np.empty((n_act, MOVES_PER_ACTION), np.int64)
        start = np.empty((n_act, 2), np.int64)
        for j, i in enumerate(movers):  # per-row streams: the draws stay in each episode's own order
            u[j] = rows[i].noise_rng.random(MOVES_PER_ACTION)
            alt[j] = rows[i].noise_rng.integers(0, NUM_MOVES - 1, size=MOVES_PER_ACTION)
            start[j] = rows[i].pixel
        commanded[movers] = a[:, None]
        moved = np.where(u < self.transition_noise, OTHER_MOVES[a[:, None], alt], a[:, None])
        path = np.empty((n_act, MOVES_PER_ACTION + 1, 2), np.int64)
        path[:, 0] = start
        path[:, 1:] = start[:, None] + np.cumsum(DELTAS[moved], axis=1)
        n = self.image_size
        inside = ((path >= 0) & (path < n)).all(axis=2)  # (n_act, M + 1): each path point on the image
        cmd, target = move_targets(task.plane(path), self.substeps)
        cmd, target = cmd.reshape(n_act, -1, 2), target.reshape(n_act, -1, 2)
        states0 = np.stack([rows[i].state for i in movers])
        out = self.stepper.run(
            [rows[i].model for i in movers],
            states0,
            task.move_controls(self, target),
            [rows[i].signature for i in movers],
            control_spec=task.control_spec,
        )
        base = rows[movers[0]].base
        qv_idx = np.array([base.state_qvel(dof) for dof in base.finger_dof])
        # one fancy index straight to (n, 5, tau, 2), not through a (n, 5, tau, nstate) copy
        readings = out[:, self.sample_idx[:, :, None], qv_idx]
        err_px = max_error_px(task.tracking_error(out, base, cmd), self.pitch)
        failures = rollout_failures(out, states0[:, 0], err_px, sim.MAX_TRACKING_ERROR_PX)
        ok = [j for j in range(n_act) if failures[j] is None]
        for j in range(n_act):
            if failures[j] is not None:
                errors[movers[j]] = failures[j]
        if not ok:
            return
        # the readings of every trusted row in one cast and one clip (both elementwise: the same values
        # as row by row); the noise is still drawn from each row's own stream
        r = readings[ok].astype(np.float32)
        sigma = self.observation_noise
        if sigma > 0:
            for q, j in enumerate(ok):
                noise = rows[movers[j]].noise_rng.normal(0.0, sigma, size=r[q].shape)
                r[q] += noise.astype(np.float32)
        ok_rows = [movers[j] for j in ok]
        tactile[ok_rows] = np.clip(r, -TACTILE_LIMIT, TACTILE_LIMIT)
        track[ok_rows] = err_px[ok]
        speed[ok_rows] = np.abs(readings[ok]).max(axis=(1, 2, 3))
        for j, i in zip(ok, ok_rows, strict=True):
            rows[i].state = out[j, -1].copy()
            task.after_move(rows[i])
            paths[i] = (path[j], moved[j], inside[j])

    def _append_record(self, row: Row, path, moved, commanded, tactile, inside) -> None:
        rec = row.record
        for m in range(MOVES_PER_ACTION):
            if not inside[m + 1]:
                rec["open"] = False  # the pixel left the image: the rest of the episode is not recorded
                return
            rec["pixels"].append(path[m + 1].copy())
            rec["actions"].append(int(commanded[m]))
            rec["moved"].append(int(moved[m]))
            rec["tactile"].append(tactile[m].copy())

    # -- outputs --------------------------------------------------------------------------------------
    def beliefs(self) -> np.ndarray:
        """``(B, H, W)`` float32 beliefs after the last reset or step."""
        return self._beliefs

    def info(self, i: int) -> dict[str, Any]:
        row = self.rows[i]
        return {
            "pixel": row.pixel.copy(),
            "estimate": row.estimate.copy(),
            "is_success": bool(self.task.is_success(row)),
            **self.task.info(row),
        }

    def observation(self, i: int) -> dict[str, np.ndarray]:
        row = self.rows[i]
        obs = {
            "depth": row.depth.copy(),
            "belief": np.array(self._beliefs[i], dtype=np.float32),
            "tactile": row.tactile.copy(),
        }
        return {**obs, **{k: v[0] for k, v in self.task.observation_extra(self, [row]).items()}}

    def batch_observation(self) -> dict[str, np.ndarray]:
        """Every row's :meth:`observation` stacked on a leading batch axis, built as whole arrays."""
        obs = {
            "depth": np.stack([r.depth for r in self.rows]),
            "belief": np.array(self._beliefs, dtype=np.float32),
            "tactile": np.stack([r.tactile for r in self.rows]),
        }
        return {**obs, **self.task.observation_extra(self, self.rows)}

    def frame(self, i: int, scale: int = 4) -> np.ndarray:
        row = self.rows[i]
        if row.depth is None:
            raise RuntimeError("render: call reset() first")
        goal = self.task.render_goal(row)
        return render_frame(
            row.depth, self._beliefs[i], row.trail, row.pixel, row.estimate, goal, scale=scale
        )

    def episode_record(self, i: int) -> dict[str, np.ndarray]:
        """Row ``i``'s per-move data (see :meth:`envs.core.env.TaskEnv.episode_record`)."""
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
