"""The one gymnasium ``Env`` of every task: row 0 of a batched :class:`~envs.core.pipeline.Core`.

A single environment is a core with one row, so it agrees with the vector environment by construction
(``tests/test_envs_vector.py`` checks it). The task's hooks give its observations, rewards and info;
this class gives the gymnasium API and the accessors (camera, filter, MuJoCo model, episode record).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from .pipeline import Core, check_action
from .registry import get_task


class CoreAccess:
    """What the single and the vector environment both expose of their core ``self._core``."""

    _core: Core

    @property
    def task(self):
        """The task's hooks (:class:`envs.core.pipeline.Task`)."""
        return self._core.task

    @property
    def filter(self):
        """The batched ``tactile_bayes.Filter`` this environment steps (``B = num_envs``, 1 for a single env)."""
        return self._core.filter

    @property
    def camera(self):
        return self._core.camera

    @property
    def finger_geometry(self) -> dict[str, Any]:
        """The fingers as the filter factories see them (``filter_env_info()["finger_geometry"]``)."""
        return self._core.finger_geometry

    def filter_env_info(self) -> dict[str, Any]:
        return self._core.env_info()

    def world_to_pixel(self, points) -> np.ndarray:
        """``(N, 3)`` world points -> ``(N, 2)`` float ``(row, col)``; pixel centres are integers."""
        return self._core.camera.world_to_pixel(points)

    def pixel_to_world(self, pixels, *args, **kwargs) -> np.ndarray:
        """``(N, 2)`` ``(row, col)`` -> ``(N, 3)`` world points on the hand's plane (or the given one:
        the tabletop's ``height``, the drawer's ``y``)."""
        return self._core.task.pixel_to_world(pixels, *args, **kwargs)


class TaskEnv(CoreAccess, gym.Env):
    """One environment of the registered task :attr:`task_name` (use the ids through ``gym.make``).

    Args (all keyword):
        filter: a registered name (``envs.available_filters()``), a ``tactile_bayes.Filter`` (reset with
            batch size 1), a factory ``callable(batch_size) -> Filter``, or None for the task's default.
        transition_noise: probability that a pixel move goes in another direction than commanded.
        observation_noise: standard deviation of Gaussian noise added to every tactile reading (rad/s).
        depth_noise: None (exact depth), True, a scale factor, a dict or an :class:`envs.DepthNoise`.
        image_size: depth image and belief size (square).
        tau: samples per pixel move and finger (a move takes ``sim.substeps_per_move(tau)`` steps of 4 ms).
        max_steps: actions before truncation (the task's default: 32 on the tabletop, 16 for the drawer).
        belief_boundary: the belief's rule for a pixel move off the image, on a filter whose transition
            has one (``tactile_bayes.KernelTransition.boundary``): ``"stay"`` (the default, what the
            shipped policies were trained with) keeps the probability on the edge; ``"exit"`` drops it,
            so the belief is conditioned on the hand still being on the image, as it must be while the
            episode runs (leaving ends it).
        render_mode: None or ``"rgb_array"``.
        record: keep the episode's per-move data for :meth:`episode_record`.
        **task arguments**: the task's own (tabletop: ``scene``; drawer: ``handles``, ``max_displacement``,
            ``prior_window``, ``prior_center``).
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 4}
    task_name: ClassVar[str] = ""

    def __init__(self, *, render_mode: str | None = None, **kwargs):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self._core = make_core(self.task_name, num_envs=1, **kwargs)
        self.observation_space = self._core.observation_space()
        self.action_space = spaces.Discrete(self._core.num_actions)
        self._started = False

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
        task = self._core.task
        a = check_action(action, self._core.num_actions, task.action_names)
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

    # -- the camera and the world (and CoreAccess's) ------------------------------------------------------
    @property
    def intrinsic_matrix(self) -> np.ndarray:
        """``(3, 3)`` ``M_int`` of the depth camera."""
        return self._core.camera.intrinsic_matrix

    @property
    def extrinsic_matrix(self) -> np.ndarray:
        """``(3, 4)`` ``M_ext = [R | t]``, world -> camera."""
        return self._core.camera.extrinsic_matrix

    @property
    def model(self) -> mujoco.MjModel:
        """The episode's MjModel. A scene preset compiles it once and re-places its objects every episode
        (see ``envs.sim.placement``), so edits to it persist into later episodes."""
        return self._core.rows[0].model

    @property
    def data(self) -> mujoco.MjData:
        """The episode's MjData as set up at reset (stepping runs in rollout threads; see :meth:`sim_state`)."""
        return self._core.rows[0].data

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

    # -- what a task adds to its episodes -------------------------------------------------------------------
    @property
    def scene(self):
        """The tabletop's current scene."""
        return self._row_attr("scene")

    @property
    def presets(self) -> dict[str, int]:
        return dict(self._core.task.presets)

    @property
    def handle(self):
        """The drawer's current handle."""
        return self._row_attr("handle")

    @property
    def prior(self) -> np.ndarray:
        """``(H, W)`` the episode's initial-belief window (unnormalised, 0/1)."""
        return self._row_attr("prior").copy()

    def oracle_actions(self) -> list[int]:
        """The task's scripted reference actions from the current state (drawer, localisation; uses the truth)."""
        return self._core.task.oracle_actions(self._core.rows[0])

    def _row_attr(self, name: str):
        value = getattr(self._core.rows[0], name, None)
        if value is None:
            raise AttributeError(
                f"{type(self).__name__}: the {self.task_name!r} task has no {name!r} (or no reset yet)"
            )
        return value


def make_core(task: str, *, num_envs: int, nthread: int = 0, walk: bool = False, **kwargs) -> Core:
    """A :class:`Core` of the registered task ``task``; ``kwargs`` are the core's and the task's arguments.
    ``walk``: moves only, no reward or success (random walks for filter data)."""
    spec = get_task(task)
    core_kw = {k: kwargs.pop(k) for k in CORE_ARGS if k in kwargs}
    hooks = spec.hooks(**kwargs)
    hooks.walk = walk
    return Core(hooks, num_envs=num_envs, nthread=nthread, **core_kw)


CORE_ARGS = (
    "filter", "transition_noise", "observation_noise", "depth_noise", "image_size", "tau", "max_steps", "record",
    "belief_boundary",
)  # fmt: skip
