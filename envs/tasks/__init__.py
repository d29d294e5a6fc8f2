"""The shipped tasks, each only its hooks (:class:`envs.core.pipeline.Task`):

* :mod:`envs.tasks.tabletop`: the tabletop scene (models, camera, start pixel), shared by
* :mod:`envs.tasks.localization` (``TactileLocalization-v0``) and
* :mod:`envs.tasks.navigation` (``TactileNavigation-v0``);
* :mod:`envs.tasks.drawer` (``DrawerOpening-v0``): the drawer front, its prior window and GRASP.
"""

from __future__ import annotations


def walk_task(scene) -> tuple[str, dict]:
    """The task and task arguments of random walks over ``scene``: ``"drawer"`` for walks over drawer
    fronts (the drawer task), else a tabletop preset or :class:`envs.Scene` (localization's episodes,
    started anywhere on the image: ``start_margin=0``, the whole-image variant)."""
    if isinstance(scene, str) and scene == "drawer":
        return "drawer", {}
    # Walks cover the whole image, not only the task's start square: the filter must track the hand
    # wherever it goes before it leaves, and the shipped filter was trained and judged on such walks.
    return "localization", {"scene": scene, "start_margin": 0}
