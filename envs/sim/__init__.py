"""The MuJoCo side of the environments: model builders, the cameras, batched stepping and rendering.

* :mod:`envs.sim.tabletop`: the physics every task shares (time step, hand, compliant fingers, the
  batched :class:`~envs.sim.tabletop.Stepper` over ``mujoco.rollout``, model :class:`~envs.sim.tabletop.Layout`)
  and the tabletop scene's builder and top-down :class:`~envs.sim.tabletop.Camera`;
* :mod:`envs.sim.drawer`: the drawer front, its handles, the front-facing camera and the grip servos;
* :mod:`envs.sim.render`: the ``rgb_array`` frame of any task;
* :mod:`envs.sim.placement`: a new preset scene written into a compiled tabletop model, exactly as a
  fresh compile would give it (a preset's row compiles once, not every episode).

``envs.sim`` itself re-exports :mod:`envs.sim.tabletop`'s public names (``from envs import sim`` then
``sim.Camera``, ``sim.TIMESTEP``, ...), the names scripts and the oracle have always used.
"""

from .tabletop import *  # noqa: F403
