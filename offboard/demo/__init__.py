"""``cvarl demo``: the whole loop on one machine, the simulated fleet learning to pass and shoot.

:mod:`~cvarl.offboard.demo.configs` writes the configs of a run, :mod:`~cvarl.offboard.demo.run`
runs its phases, :mod:`~cvarl.offboard.demo.report` writes the report folder.
"""
