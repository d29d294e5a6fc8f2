"""MuJoCo tabletop environments for visually conditioned tactile localisation and navigation.

``import envs`` registers ``TactileLocalization-v0`` and ``TactileNavigation-v0`` with gymnasium::

    import gymnasium as gym
    import envs

    env = gym.make("TactileLocalization-v0", scene="cluttered", transition_noise=0.05)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(envs.EAST)

    vec = envs.make_vec("TactileNavigation-v0", num_envs=8, scene="mesh")

See :mod:`envs.tabletop` (tasks, observations, rewards), :mod:`envs.sim` (physics, camera, depth
normalisation), :mod:`envs.scene` (scenes and presets), :mod:`envs.vector` (batched stepping,
autoreset) and :mod:`envs.filters` (the belief filters the environments run).
"""

from __future__ import annotations

import gymnasium as gym

from tactile_bayes.actions import EAST, NORTH, SOUTH, WEST

from .depth_noise import DepthNoise
from .filters import available_filters, default_filter_name, make_filter, register_filter
from .scene import PRESETS, PRIMITIVE_TYPES, MeshObject, Primitive, Scene, sample_scene
from .tabletop import TabletopEnv, TactileLocalizationEnv, TactileNavigationEnv
from .vector import ENV_IDS, TabletopVectorEnv, make_vec

__all__ = [
    "NORTH",
    "SOUTH",
    "EAST",
    "WEST",
    "Scene",
    "Primitive",
    "MeshObject",
    "PRESETS",
    "PRIMITIVE_TYPES",
    "sample_scene",
    "DepthNoise",
    "TabletopEnv",
    "TactileLocalizationEnv",
    "TactileNavigationEnv",
    "TabletopVectorEnv",
    "make_vec",
    "ENV_IDS",
    "make_filter",
    "register_filter",
    "available_filters",
    "default_filter_name",
]

for _id, _entry, _vec in (
    ("TactileLocalization-v0", "envs.tabletop:TactileLocalizationEnv", "envs.vector:LocalizationVectorEnv"),
    ("TactileNavigation-v0", "envs.tabletop:TactileNavigationEnv", "envs.vector:NavigationVectorEnv"),
):
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_entry, vector_entry_point=_vec)

# The drawer task (envs.drawer). envs.make_vec looks ids up in envs.vector's tables: add it there.
from . import vector as _vector  # noqa: E402
from .drawer import DrawerOpeningEnv, DrawerVectorEnv, generate_drawer_walks  # noqa: E402

__all__ += ["DrawerOpeningEnv", "DrawerVectorEnv", "generate_drawer_walks"]
_vector.ENV_IDS.setdefault("DrawerOpening-v0", "drawer")
_vector._TASK_VECTOR.setdefault("drawer", DrawerVectorEnv)
if "DrawerOpening-v0" not in gym.registry:
    gym.register(
        id="DrawerOpening-v0",
        entry_point="envs.drawer:DrawerOpeningEnv",
        vector_entry_point="envs.drawer:DrawerVectorEnv",
    )
