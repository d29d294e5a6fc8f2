"""The public task registry that ``gym.make`` and ``envs.make_vec`` both read.

``register_task(name, hooks, env_id=...)`` records a task (its :class:`~envs.core.pipeline.Task` hooks
class, or ``"module:Class"`` to import on first use) and registers ``env_id`` with gymnasium, with entry
points (``envs.core.make``, named as strings) that build this package's one
:class:`~envs.core.env.TaskEnv` / :class:`~envs.core.vector.TaskVectorEnv` for the task. The registry holds
specs only and imports no other module of the package: ``import envs`` registers the shipped tasks by name.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

import gymnasium as gym


@dataclass
class TaskSpec:
    name: str
    hooks_ref: object  # a Task subclass, or "module:Class"
    env_id: str | None = None
    class_name: str | None = None  # the public names of the env classes (e.g. "DrawerOpening")
    _classes: dict = field(default_factory=dict, repr=False)

    @property
    def hooks(self):
        if isinstance(self.hooks_ref, str):
            module, _, attr = self.hooks_ref.partition(":")
            self.hooks_ref = getattr(importlib.import_module(module), attr)
        return self.hooks_ref


_TASKS: dict[str, TaskSpec] = {}
_IDS: dict[str, str] = {}


def register_task(
    name: str, hooks, *, env_id: str | None = None, class_name: str | None = None, overwrite: bool = False
) -> TaskSpec:
    """Register a task: ``hooks`` is its :class:`~envs.core.pipeline.Task` subclass (or ``"module:Class"``).

    With ``env_id``, ``gym.make(env_id, **kwargs)`` and ``envs.make_vec(env_id, n, **kwargs)`` build it
    (``kwargs``: the environments' arguments and the hooks' own). ``class_name`` names its env classes
    (``<class_name>Env``, ``<class_name>VectorEnv``; default from ``name``).
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"register_task: name must be a non-empty string, got {name!r}")
    if not (isinstance(hooks, str) and ":" in hooks) and not isinstance(hooks, type):
        raise TypeError(f"register_task: hooks must be a Task subclass or 'module:Class', got {hooks!r}")
    if (name in _TASKS or (env_id is not None and env_id in _IDS)) and not overwrite:
        raise ValueError(f"register_task: {name!r} / {env_id!r} is already registered (pass overwrite=True)")
    if env_id is not None and env_id in gym.registry and env_id not in _IDS and not overwrite:
        raise ValueError(f"register_task: {env_id!r} is a gymnasium id of another package")
    spec = TaskSpec(name, hooks, env_id, class_name or name.title().replace("_", ""))
    _TASKS[name] = spec
    if env_id is not None:
        _IDS[env_id] = name
        # string entry points with the task in the spec's kwargs: the spec stays serialisable
        gym.register(
            id=env_id,
            entry_point="envs.core.make:make_env",
            vector_entry_point="envs.core.make:make_vector_env",
            kwargs={"task": name},
        )
    return spec


def get_task(name: str) -> TaskSpec:
    if name not in _TASKS:
        raise ValueError(f"unknown task {name!r}; registered tasks are {sorted(_TASKS)}")
    return _TASKS[name]


def task_for_id(env_id: str) -> str:
    if env_id not in _IDS:
        raise ValueError(f"make_vec: unknown env_id {env_id!r}; expected one of {sorted(_IDS)}")
    return _IDS[env_id]


def registered_ids() -> dict[str, str]:
    """``{env_id: task name}`` of every registered task with a gymnasium id."""
    return dict(_IDS)
