"""The core every task shares:

* :mod:`envs.core.pipeline`: the one batched per-action pipeline (:class:`~envs.core.pipeline.Core`) and
  the :class:`~envs.core.pipeline.Task` hooks a task supplies;
* :mod:`envs.core.env` / :mod:`envs.core.vector`: the one gymnasium ``Env`` and the one ``VectorEnv``;
* :mod:`envs.core.registry`: :func:`register_task` (specs only), read by ``gym.make`` and ``envs.make_vec``;
* :mod:`envs.core.make`: the tasks' env classes and the functions that build them (``make_vec``);
* :mod:`envs.core.filters`: the belief filters by name, and stepping / restarting rows of a batch;
* :mod:`envs.core.walks`: random walks of any task, for filter data.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "Core": "pipeline", "Row": "pipeline", "Task": "pipeline", "MOVES_PER_ACTION": "pipeline",
    "TACTILE_LIMIT": "pipeline", "TaskEnv": "env", "make_core": "env", "TaskVectorEnv": "vector",
    "make_vec": "make", "register_task": "registry", "generate_walks": "walks",
}  # fmt: skip
__all__ = sorted(_LAZY)


def __getattr__(name: str):
    # imported on first use: the registry must be importable without torch and MuJoCo
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
