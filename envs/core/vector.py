"""The one ``VectorEnv`` of every task: ``envs.make_vec(env_id, num_envs, **kwargs)``.

All sub-environments advance their physics in one ``mujoco.rollout`` call per action (one model per
environment, ``nthread`` worker threads; default: one per CPU core, at most ``num_envs``) and their
beliefs are one batched filter (``B = num_envs``). Given the same seeds and actions it returns exactly
what ``num_envs`` separate environments return: sub-environment ``i`` of ``reset(seed=s)`` is the
single environment of ``reset(seed=s + i)``. A sub-environment that is not stepped (finished, or
starting a new episode) keeps its belief as it is: its filter row is masked, not stepped.

Autoreset (``autoreset_mode``, gymnasium's ``AutoresetMode``):

* ``NEXT_STEP`` (default, gymnasium's default): the step after a sub-environment terminates or
  truncates resets it and ignores its action; that step returns its first observation, reward 0 and
  ``terminated = truncated = False``.
* ``SAME_STEP``: a finished sub-environment is reset within the same ``step``; the returned observation
  is the new episode's first, and the finished one's last observation and info are in
  ``infos["final_obs"]`` / ``infos["final_info"]``.
* ``DISABLED``: finished sub-environments keep returning their last observation, reward 0 and the
  ``terminated`` / ``truncated`` they ended with, until ``reset(options={"reset_mask": mask})``
  restarts them.

``filter=`` is a registered name (built for ``num_envs``), a ``tactile_bayes.Filter`` object (reset
with ``num_envs`` images, so any HistogramFilter works), or a factory ``callable(batch_size) -> Filter``.
With ``record=True``, :meth:`TaskVectorEnv.episode_record` gives sub-environment ``i``'s current
episode; call it on the step that ends an episode (before the autoreset replaces it).
"""

from __future__ import annotations

import os
from typing import ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .env import CoreAccess, make_core
from .pipeline import check_actions


def as_autoreset_mode(mode) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        return mode
    if isinstance(mode, str):
        for m in AutoresetMode:
            if mode.lower().replace("_", "") in (m.value.lower(), m.name.lower().replace("_", "")):
                return m
    raise ValueError(f"autoreset_mode: expected one of {[m.name for m in AutoresetMode]}, got {mode!r}")


class TaskVectorEnv(CoreAccess, VectorEnv):
    """``num_envs`` environments of the task :attr:`task_name` stepped together (see the module docstring)."""

    task_name: ClassVar[str] = ""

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
        self._core = make_core(self.task_name, num_envs=num_envs, nthread=nthread, **kwargs)
        self.num_envs = self._core.num_envs
        self.render_mode = render_mode
        self.autoreset_mode = as_autoreset_mode(autoreset_mode)
        self.metadata = {
            "autoreset_mode": self.autoreset_mode,
            "render_modes": ["rgb_array"],
            "render_fps": 4,
        }
        self.single_observation_space = self._core.observation_space()
        self.single_action_space = spaces.Discrete(self._core.num_actions)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._needs_reset = np.zeros(self.num_envs, bool)
        self._started = False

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

    def _infos(self, per_row: list[dict]) -> dict:
        """gymnasium's batched infos (``_add_info`` row by row), built key by key where the values are plain
        scalars or arrays (:func:`stack_infos`): the row-by-row merge's dict rebuilding was one of the
        larger Python costs of a step."""
        fast = stack_infos(per_row)
        if fast is not None:
            return fast
        infos: dict = {}
        for i, info in enumerate(per_row):
            infos = self._add_info(infos, info, i)
        return infos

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
        self._core.reset(rows, self._seed_rows(rows, seed))
        self._needs_reset[rows] = False
        self._started = True
        return self._core.batch_observation(), self._infos([self._core.info(i) for i in range(self.num_envs)])

    def step(self, actions):
        if not self._started:
            raise RuntimeError("step: call reset() before step()")
        core = self._core
        actions = check_actions(actions, self.num_envs, core.num_actions, core.task.action_names)
        mode = self.autoreset_mode
        resetting = np.flatnonzero(self._needs_reset).tolist() if mode == AutoresetMode.NEXT_STEP else []
        active = [i for i in range(self.num_envs) if not core.rows[i].done and not self._needs_reset[i]]
        self._needs_reset[:] = False
        out = core.step(
            actions, active=active, resetting=resetting, reset_rngs=[self._rngs[i] for i in resetting]
        )
        rewards, terminated, truncated, infos = (
            out["reward"],
            out["terminated"],
            out["truncated"],
            out["infos"],
        )
        done = [i for i in active if terminated[i] or truncated[i]]
        if mode == AutoresetMode.SAME_STEP and done:
            final = {i: (core.observation(i), infos[i]) for i in done}
            core.reset(done, [self._rngs[i] for i in done])
            for i in done:
                infos[i] = {**core.info(i), "final_obs": final[i][0], "final_info": final[i][1]}
        elif mode == AutoresetMode.NEXT_STEP:
            self._needs_reset[done] = True
        elif mode == AutoresetMode.DISABLED:
            for i in range(self.num_envs):
                if core.rows[i].done and i not in active:
                    terminated[i], truncated[i] = core.rows[i].ended
        return core.batch_observation(), rewards, terminated, truncated, self._infos(infos)

    def render(self):
        if self.render_mode is None:
            return None
        return tuple(self._core.frame(i) for i in range(self.num_envs))

    def close_extras(self, **kwargs):
        self._core.close()

    # -- extras (and CoreAccess's) --------------------------------------------------------------------------
    def episode_record(self, i: int) -> dict[str, np.ndarray]:
        """Sub-environment ``i``'s current episode (see ``TaskEnv.episode_record``)."""
        if not 0 <= int(i) < self.num_envs:
            raise IndexError(f"episode_record: environment index {i} out of range 0..{self.num_envs - 1}")
        return self._core.episode_record(int(i))

    def oracle_actions(self, i: int) -> list[int]:
        """The task's scripted reference actions for sub-environment ``i`` (drawer, localisation; uses the truth)."""
        return self._core.task.oracle_actions(self._core.rows[int(i)])


_SCALARS = (bool, int, float)


def stack_infos(per_row: list[dict]) -> dict | None:
    """What ``VectorEnv._add_info`` row by row over ``per_row`` returns, or None where that is not this
    simple case: every value a Python bool/int/float or a numpy array, of one type (arrays: one dtype
    and shape) per key. As there, keys come in the order they first appear, each key's array is typed by
    its first row, rows without the key hold zeros and ``_key`` says which rows have it."""
    n = len(per_row)
    firsts: dict = {}
    for info in per_row:
        for key, value in info.items():
            if key not in firsts:
                firsts[key] = value
    out: dict = {}
    for key, first in firsts.items():
        kind = type(first)
        if kind in _SCALARS:
            array = np.zeros(n, dtype=kind)
        elif kind is np.ndarray:
            array = np.zeros((n, *first.shape), dtype=first.dtype)
        else:
            return None
        mask = np.zeros(n, dtype=np.bool_)
        for i, info in enumerate(per_row):
            if key in info:
                v = info[key]
                if type(v) is not kind or (
                    kind is np.ndarray and (v.dtype != first.dtype or v.shape != first.shape)
                ):
                    return None
                array[i] = v
                mask[i] = True
        out[key] = array
        out[f"_{key}"] = mask
    return out
