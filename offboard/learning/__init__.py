"""Learning: tasks and scenarios, episodes, encoders, learners, the teacher, the curriculum.

The trainer daemon (:mod:`cvarl.offboard.trainer`) and the experiments (Table 1, Table 2)
both build on this package; the trainer never imports the experiments.
"""
