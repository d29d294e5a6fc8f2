"""MuJoCo environments for visually conditioned tactile localisation, navigation and drawer opening.

``import envs`` registers ``TactileLocalization-v0``, ``TactileNavigation-v0`` and ``DrawerOpening-v0``
with gymnasium (cheaply: the simulator and the filters are imported on first use)::

    import gymnasium as gym
    import envs

    env = gym.make("TactileLocalization-v0", scene="cluttered", transition_noise=0.05)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(envs.EAST)

    vec = envs.make_vec("TactileNavigation-v0", num_envs=8, scene="mesh")

Layout:

* ``envs/core/``: the one batched per-action pipeline and the hooks a task supplies (``pipeline``), the
  one gymnasium ``Env`` (``env``) and ``VectorEnv`` (``vector``), the task registry (``registry``:
  :func:`register_task`), the belief filters by name (``filters``) and random walks (``walks``);
* ``envs/tasks/``: the tasks, hooks only: ``tabletop`` (the scene localization and navigation share),
  ``localization``, ``navigation``, ``drawer``;
* ``envs/sim/``: the MuJoCo model builders (``tabletop``, ``drawer``) and the frame renderer;
* ``scene.py`` (tabletop scenes and presets), ``meshes.py`` (the shipped meshes), ``depth_noise.py``,
  ``oracle.py`` (the sweep and the simulated observation model).

A new task is a module of :class:`envs.core.pipeline.Task` hooks and one :func:`register_task` call.
"""

from __future__ import annotations

import importlib

from .core.registry import register_task, registered_ids

register_task(
    "localization",
    "envs.tasks.localization:LocalizationTask",
    env_id="TactileLocalization-v0",
    class_name="TactileLocalization",
)
register_task(
    "navigation",
    "envs.tasks.navigation:NavigationTask",
    env_id="TactileNavigation-v0",
    class_name="TactileNavigation",
)
register_task("drawer", "envs.tasks.drawer:DrawerTask", env_id="DrawerOpening-v0", class_name="DrawerOpening")

# public name -> (module, attribute), imported on first use
_LAZY = {
    **{n: ("tactile_bayes.actions", n) for n in ("NORTH", "SOUTH", "EAST", "WEST")},
    **{
        n: (".scene", n)
        for n in ("Scene", "Primitive", "MeshObject", "PRESETS", "PRIMITIVE_TYPES", "sample_scene")
    },
    "DepthNoise": (".depth_noise", "DepthNoise"),
    **{
        n: (".core.filters", n)
        for n in ("make_filter", "register_filter", "available_filters", "default_filter_name")
    },
    "Task": (".core.pipeline", "Task"),
    "TaskEnv": (".core.env", "TaskEnv"),
    "TabletopEnv": (".core.env", "TaskEnv"),  # the old base class of the tabletop envs
    "TaskVectorEnv": (".core.vector", "TaskVectorEnv"),
    "TabletopVectorEnv": (".core.vector", "TaskVectorEnv"),  # the old base class of the vector envs
    "make_vec": (".core.make", "make_vec"),
    "generate_walks": (".core.walks", "generate_walks"),
    "generate_drawer_walks": (".tasks.drawer", "generate_drawer_walks"),
    "drawer_sim": (".sim.drawer", None),  # the drawer's model builder's old name
}
_CLASSES = {
    "TactileLocalizationEnv": ("localization", "env"),
    "TactileNavigationEnv": ("navigation", "env"),
    "DrawerOpeningEnv": ("drawer", "env"),
    "TactileLocalizationVectorEnv": ("localization", "vector"),
    "TactileNavigationVectorEnv": ("navigation", "vector"),
    "DrawerOpeningVectorEnv": ("drawer", "vector"),
    "LocalizationVectorEnv": ("localization", "vector"),  # the old names
    "NavigationVectorEnv": ("navigation", "vector"),
    "DrawerVectorEnv": ("drawer", "vector"),
}
__all__ = sorted({*_LAZY, *_CLASSES, "register_task", "ENV_IDS"} - {"drawer_sim"})


def __getattr__(name: str):
    if name in _LAZY:
        module, attr = _LAZY[name]
        mod = importlib.import_module(module, __name__)
        return mod if attr is None else getattr(mod, attr)
    if name in _CLASSES:
        from .core import make

        task, kind = _CLASSES[name]
        return make.env_class(task) if kind == "env" else make.vector_class(task)
    if name == "ENV_IDS":
        return registered_ids()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
