"""cvarl.sim: the simulated soccer world the paper's robots learned in.

A pymunk field with walls, a goal and lines (:mod:`cvarl.sim.field`, :mod:`cvarl.sim.world`),
an onboard camera model (:mod:`cvarl.sim.camera`) and frame rendering
(:mod:`cvarl.sim.render`), scripted agents and references (:mod:`cvarl.sim.behaviors`),
Gymnasium envs (:mod:`cvarl.sim.envs`), data collection for CVA (:mod:`cvarl.sim.collect`)
and the ``cvarl sim`` commands (:mod:`cvarl.sim.commands`). Importing this package
registers ``cvarl/Shoot-v0`` and ``cvarl/Pass-v0``, each with the batched world
(:mod:`cvarl.sim.batch`, N worlds as arrays) as its vector entry point:
``gymnasium.make_vec("cvarl/Shoot-v0", num_envs=N, vectorization_mode="vector_entry_point")``.

Example:
    import gymnasium, cvarl.sim
    from cvarl.sim import collect, make_behavior
    env = gymnasium.make("cvarl/Shoot-v0")
    data = collect(20_000, seed=0, other="move_to_ball")
"""

from cvarl.sim.behaviors import make_behavior
from cvarl.sim.collect import Collected, collect
from cvarl.sim.config import SimConfig
from cvarl.sim.envs import PassEnv, ShootEnv, register_envs
from cvarl.sim.render import SimFrameSource
from cvarl.sim.world import World

__all__ = [
    "Collected",
    "PassEnv",
    "ShootEnv",
    "SimConfig",
    "SimFrameSource",
    "World",
    "collect",
    "make_behavior",
    "register_envs",
]

register_envs()
