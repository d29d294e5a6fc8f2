"""The environment classes of registered tasks, and the functions that build them: gymnasium's entry
points (``gym.make``, ``gym.make_vec``) and :func:`make_vec`. Above the registry (specs only), the one
``Env`` and the one ``VectorEnv``; nothing below imports this module.
"""

from __future__ import annotations

from .env import TaskEnv
from .registry import TaskSpec, get_task, task_for_id
from .vector import TaskVectorEnv


def env_class(name: str) -> type:
    """The single-environment class of task ``name`` (a :class:`~envs.core.env.TaskEnv`, made once)."""
    spec = get_task(name)
    if "env" not in spec._classes:
        spec._classes["env"] = _named(TaskEnv, f"{spec.class_name}Env", name, spec)
    return spec._classes["env"]


def vector_class(name: str) -> type:
    """The vector-environment class of task ``name`` (a :class:`~envs.core.vector.TaskVectorEnv`, made once)."""
    spec = get_task(name)
    if "vector" not in spec._classes:
        spec._classes["vector"] = _named(TaskVectorEnv, f"{spec.class_name}VectorEnv", name, spec)
    return spec._classes["vector"]


def _named(base: type, cls_name: str, task: str, spec: TaskSpec) -> type:
    doc = f"``{spec.env_id or task}``: {base.__name__} of the {task!r} task.\n\n{(spec.hooks.__doc__ or '').strip()}"
    cls = type(cls_name, (base,), {"task_name": task, "__doc__": doc})
    if isinstance(spec.hooks_ref, type) and spec.hooks_ref.__module__.startswith("envs."):
        cls.__module__ = "envs"  # importable (and picklable) as envs.<cls_name>
    return cls


def make_env(task: str, **kwargs):
    """``gym.make``'s entry point: the single environment of ``task``."""
    return env_class(task)(**kwargs)


def make_vector_env(task: str, num_envs: int = 1, **kwargs):
    """``gym.make_vec``'s entry point: ``num_envs`` environments of ``task`` in one vector env."""
    return vector_class(task)(num_envs, **kwargs)


def make_vec(env_id: str, num_envs: int, **kwargs) -> TaskVectorEnv:
    """``num_envs`` copies of a registered task, stepped as one batch.

    Args:
        env_id: a registered id (``TactileLocalization-v0``, ``TactileNavigation-v0``, ``DrawerOpening-v0``
            or one of :func:`envs.register_task`).
        num_envs: number of sub-environments (>= 1).
        **kwargs: the single environment's keyword arguments (``filter``, noise, ``image_size``, ``tau``,
            ``max_steps``, ``render_mode``, ``record`` and the task's own, e.g. ``scene``), plus
            ``autoreset_mode`` and ``nthread``.
    """
    return vector_class(task_for_id(env_id))(num_envs, **kwargs)
