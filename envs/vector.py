"""Batched tabletop environments: ``envs.make_vec(env_id, num_envs, **kwargs)``.

All sub-environments advance their physics in one ``mujoco.rollout`` call per action (one model per
environment, ``nthread`` worker threads; default: one per CPU core, at most ``num_envs``) and their
beliefs are one batched filter (``B = num_envs``), updated with one tensor operation per pixel move.
Given the same seeds and actions it returns exactly what ``num_envs`` separate environments return:
sub-environment ``i`` of ``reset(seed=s)`` is the single environment of ``reset(seed=s + i)``.

Autoreset (``autoreset_mode``, gymnasium's ``AutoresetMode``):

* ``NEXT_STEP`` (default, gymnasium's default): the step after a sub-environment terminates or
  truncates resets it and ignores its action; that step returns its first observation, reward 0 and
  ``terminated = truncated = False``.
* ``SAME_STEP``: a finished sub-environment is reset within the same ``step``; the returned observation
  is the new episode's first, and the finished one's last observation and info are in
  ``infos["final_obs"]`` / ``infos["final_info"]``.
* ``DISABLED``: finished sub-environments keep returning their last observation (reward 0) until
  ``reset(options={"reset_mask": mask})`` restarts them.

``filter=`` is a registered name (built for ``num_envs``), a ``tactile_bayes.Filter`` object (reset
with ``num_envs`` images, so any HistogramFilter works), or a factory ``callable(batch_size) -> Filter``.
With ``record=True``, :meth:`TabletopVectorEnv.episode_record` gives sub-environment ``i``'s current
episode; call it on the step that ends an episode (before the autoreset replaces it).
"""

from __future__ import annotations

import os

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .tabletop import TabletopCore, TactileLocalizationEnv, TactileNavigationEnv

ENV_IDS = {"TactileLocalization-v0": "localization", "TactileNavigation-v0": "navigation"}
_TASK_ENV = {"localization": TactileLocalizationEnv, "navigation": TactileNavigationEnv}


def _autoreset_mode(mode) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        return mode
    if isinstance(mode, str):
        for m in AutoresetMode:
            if mode.lower().replace("_", "") in (m.value.lower(), m.name.lower().replace("_", "")):
                return m
    raise ValueError(f"autoreset_mode: expected one of {[m.name for m in AutoresetMode]}, got {mode!r}")


class TabletopVectorEnv(VectorEnv):
    """``num_envs`` tabletop environments stepped together (see the module docstring).

    A subclass over another batched core (the drawer's) overrides :meth:`_make_core` and
    ``num_actions``; seeding, autoreset and batching are shared."""

    task = "localization"
    num_actions = 4

    def _make_core(self, num_envs: int, nthread: int, **kwargs):
        return TabletopCore(num_envs=num_envs, task=self.task, nthread=nthread, **kwargs)

    def __init__(
        self,
        num_envs: int,
        *,
        autoreset_mode=AutoresetMode.NEXT_STEP,
        nthread: int | None = None,
        render_mode: str | None = None,
        **kwargs,
    ):
        if nthread is None:
            nthread = min(int(num_envs), os.cpu_count() or 1) if int(num_envs) > 1 else 0
        if render_mode is not None and render_mode != "rgb_array":
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self._core = self._make_core(num_envs, nthread, **kwargs)
        self.num_envs = self._core.num_envs
        self.render_mode = render_mode
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.metadata = {
            "autoreset_mode": self.autoreset_mode,
            "render_modes": ["rgb_array"],
            "render_fps": 4,
        }
        self.single_observation_space = self._core.observation_space()
        self.single_action_space = spaces.Discrete(self.num_actions)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._needs_reset = np.zeros(self.num_envs, bool)
        self._final_obs: list[dict | None] = [None] * self.num_envs
        self._started = False

    # -- helpers ----------------------------------------------------------------------------------------
    def _seed_rows(self, rows: list[int], seed) -> list[np.random.Generator]:
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset: expected {self.num_envs} seeds, got {len(seeds)}")
        out = []
        for i in rows:
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
            out.append(self._rngs[i])
        return out

    def _batch_obs(self) -> dict[str, np.ndarray]:
        obs = self._core.batch_observation()
        for i in range(self.num_envs):
            if self._final_obs[i] is not None:  # DISABLED mode: finished rows repeat their last observation
                for k, v in self._final_obs[i].items():
                    obs[k][i] = v
        return obs

    def _infos(self, per_row: list[dict]) -> dict:
        infos: dict = {}
        for i, info in enumerate(per_row):
            infos = self._add_info(infos, info, i)
        return infos

    def _check_actions(self, actions) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(
                f"actions: expected {self.num_envs} integers in 0..3 (shape ({self.num_envs},)), "
                f"got dtype {a.dtype}, shape {a.shape}"
            )
        if ((a < 0) | (a > 3)).any():
            raise ValueError(f"actions: expected values in 0..3 (NORTH, SOUTH, EAST, WEST), got {a.tolist()}")
        return a.astype(np.int64)

    # -- gymnasium API ------------------------------------------------------------------------------------
    def reset(self, *, seed=None, options: dict | None = None):
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"reset: unsupported options {sorted(options)} (only 'reset_mask')")
        if mask is None:
            rows = list(range(self.num_envs))
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(f"reset_mask: expected a bool array of shape ({self.num_envs},)")
            if not self._started and not mask.all():
                raise ValueError("reset_mask: the first reset must reset every environment")
            rows = [int(i) for i in np.flatnonzero(mask)]
        rngs = self._seed_rows(rows, seed)
        self._core.reset(rows, rngs)
        for i in rows:
            self._needs_reset[i] = False
            self._final_obs[i] = None
        self._started = True
        return self._batch_obs(), self._infos([self._core.info(i) for i in range(self.num_envs)])

    def step(self, actions):
        if not self._started:
            raise RuntimeError("step: call reset() before step()")
        actions = self._check_actions(actions)
        mode = self.autoreset_mode
        resetting = (
            [i for i in range(self.num_envs) if self._needs_reset[i]]
            if mode == AutoresetMode.NEXT_STEP
            else []
        )
        active = [i for i in range(self.num_envs) if not self._core.rows[i].done and i not in resetting]
        rngs = [self._rngs[i] for i in resetting]
        out = self._core.step(actions, active=active, resetting=resetting, reset_rngs=rngs)
        rewards, terminated, truncated, infos = (
            out["reward"],
            out["terminated"],
            out["truncated"],
            out["infos"],
        )
        for i in resetting:
            self._needs_reset[i] = False
        done = [i for i in active if terminated[i] or truncated[i]]
        obs = self._batch_obs()
        if mode == AutoresetMode.SAME_STEP and done:
            final_obs = {i: {k: v[i].copy() for k, v in obs.items()} for i in done}
            final_info = {i: infos[i] for i in done}
            self._core.reset(done, [self._rngs[i] for i in done])
            obs = self._batch_obs()
            for i in done:
                infos[i] = {**self._core.info(i), "final_obs": final_obs[i], "final_info": final_info[i]}
        elif mode == AutoresetMode.NEXT_STEP:
            for i in done:
                self._needs_reset[i] = True
        elif mode == AutoresetMode.DISABLED:
            for i in done:
                self._final_obs[i] = {k: v[i].copy() for k, v in obs.items()}
            for i in range(self.num_envs):
                if i not in active and self._final_obs[i] is not None:
                    terminated[i] = self._core.rows[i].left or bool(self._core.info(i)["is_success"])
                    truncated[i] = not terminated[i]
        return obs, rewards, terminated, truncated, self._infos(infos)

    def render(self):
        if self.render_mode is None:
            return None
        return tuple(self._core.frame(i) for i in range(self.num_envs))

    def close_extras(self, **kwargs):
        self._core.close()

    # -- extras -------------------------------------------------------------------------------------------
    @property
    def filter(self):
        """The batched ``tactile_bayes.Filter`` (``B = num_envs``)."""
        return self._core.filter

    @property
    def finger_geometry(self):
        return self._core.finger_geometry

    @property
    def camera(self):
        return self._core.camera

    def world_to_pixel(self, points) -> np.ndarray:
        return self._core.camera.world_to_pixel(points)

    def pixel_to_world(self, pixels, height: float | None = None) -> np.ndarray:
        from .sim import HAND_HEIGHT

        return self._core.camera.pixel_to_world(pixels, HAND_HEIGHT if height is None else height)

    def filter_env_info(self) -> dict:
        return self._core.env_info()

    def episode_record(self, i: int) -> dict[str, np.ndarray]:
        """Sub-environment ``i``'s current episode (see ``TabletopEnv.episode_record``)."""
        if not 0 <= int(i) < self.num_envs:
            raise IndexError(f"episode_record: environment index {i} out of range 0..{self.num_envs - 1}")
        return self._core.episode_record(int(i))

    def sim_states(self) -> np.ndarray:
        return np.stack([r.state for r in self._core.rows])


class LocalizationVectorEnv(TabletopVectorEnv):
    task = "localization"


class NavigationVectorEnv(TabletopVectorEnv):
    task = "navigation"


_TASK_VECTOR = {"localization": LocalizationVectorEnv, "navigation": NavigationVectorEnv}


def make_vec(env_id: str, num_envs: int, **kwargs) -> TabletopVectorEnv:
    """``num_envs`` copies of a registered tabletop task, stepped as one batch.

    Args:
        env_id: ``"TactileLocalization-v0"`` or ``"TactileNavigation-v0"``.
        num_envs: number of sub-environments (>= 1).
        **kwargs: the single environment's keyword arguments (``scene``, ``filter``, noise, ``image_size``,
            ``tau``, ``max_steps``, ``render_mode``, ``record``), plus ``autoreset_mode`` and ``nthread``.
    """
    if env_id not in ENV_IDS:
        raise ValueError(f"make_vec: unknown env_id {env_id!r}; expected one of {sorted(ENV_IDS)}")
    return _TASK_VECTOR[ENV_IDS[env_id]](num_envs, **kwargs)
