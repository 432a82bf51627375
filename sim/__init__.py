"""cvarl.sim: the simulated soccer world the paper's robots learned in.

A pymunk field with walls, a goal and lines (:mod:`cvarl.sim.field`, :mod:`cvarl.sim.world`),
an onboard camera model (:mod:`cvarl.sim.camera`) and frame rendering
(:mod:`cvarl.sim.render`), scripted agents and references (:mod:`cvarl.sim.behaviors`),
Gymnasium envs (:mod:`cvarl.sim.envs`) and data collection for CVA
(:mod:`cvarl.sim.collect`). Importing this package registers ``cvarl/Shoot-v0`` and
``cvarl/Pass-v0``.
"""

from cvarl.sim.envs import register_envs

__all__ = ["register_envs"]

register_envs()
