"""The demo's settings and the configs it writes: trainer, two robots, the fleet.

Every file a run needs goes under ``<out>/state`` (made afresh each run: keys, the trainer's
database and bundles, each robot's models and spool, the fleet's sockets and ptys), so a
run never meets a model or a spool of an earlier one. The files are the same TOML a user
deploys (``deploy/``), with paths and sizes set for one machine.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from cvarl.offboard.trainer.keyfiles import init_keys

__all__ = ["FULL", "QUICK", "DemoPaths", "DemoSettings", "watch_text", "write_configs"]

#: The robots: r1 passes (ball, the other robot), r2 shoots (ball, goal).
ROBOTS = {"r1": "passer", "r2": "shooter"}
TASKS = {"r1": "pass", "r2": "shoot"}


@dataclass(frozen=True, kw_only=True)
class DemoSettings:
    """How big a demo run is.

    Attributes:
        samples: Samples per robot before the trainer fits (exploring).
        eval_trials: Trials of each policy, exploring then learned, on the same starts.
        trial_steps: Steps before a trial times out.
        dagger_rounds: Each robot's DAgger rounds: its student copies a teacher (the
            passer's hand-coded controller through its camera view, the sighted shooter
            through its belief), deploying the last round's network.
        dagger_trials: Fleet trials per DAgger round.
        sim_eval_episodes: The trainer's evaluation episodes per model.
        seed: Seeds the trial starts and training.
    """

    samples: int
    eval_trials: int
    trial_steps: int
    dagger_rounds: int
    dagger_trials: int
    sim_eval_episodes: int
    seed: int = 0


FULL = DemoSettings(
    samples=6000,
    eval_trials=60,
    trial_steps=450,
    dagger_rounds=15,
    dagger_trials=15,
    sim_eval_episodes=100,
)
QUICK = DemoSettings(
    samples=1500,
    eval_trials=60,
    trial_steps=240,
    dagger_rounds=2,
    dagger_trials=4,
    sim_eval_episodes=100,
)


@dataclass(frozen=True)
class DemoPaths:
    """Where a run's files are.

    Attributes:
        out: The run folder (report, logs, state).
        run_dir: The fleet's sockets and pty links: a short path of its own, since a Unix
            socket's path must fit in 108 bytes.
    """

    out: Path
    run_dir: Path

    @property
    def state(self) -> Path:
        """Everything the processes write; made afresh each run."""
        return self.out / "state"

    @property
    def logs(self) -> Path:
        """Each process's log."""
        return self.out / "logs"

    @property
    def trainer_toml(self) -> Path:
        """The trainer's config."""
        return self.state / "trainer.toml"

    @property
    def db(self) -> Path:
        """The trainer's database."""
        return self.state / "trainer" / "trainer.db"

    @property
    def bundles(self) -> Path:
        """The trainer's signed versions, named ``<sha256>.bundle``."""
        return self.state / "trainer" / "bundles"

    def robot_toml(self, robot: str) -> Path:
        """A robot's onboard config."""
        return self.state / f"{robot}.toml"

    def models(self, robot: str) -> Path:
        """The versions a robot installed (``v000001.bundle``, ...)."""
        return self.state / robot / "models"


def watch_text(paths: DemoPaths, endpoint: str, cvarl: str = "cvarl") -> str:
    """Return what the demo prints at its start: its config, its bundles, how to watch it.

    Args:
        paths: The run's files.
        endpoint: The demo's router.
        cvarl: How to run cvarl from another terminal (the demo's own, e.g.
            ``/opt/cvarl/.venv/bin/cvarl``).
    """
    installed = ", ".join(str(paths.models(robot)) for robot in ROBOTS)
    return "\n".join(
        [
            f"demo: trainer config {paths.trainer_toml}",
            f"demo: bundles: the trainer's signed versions in {paths.bundles}; the ones each "
            f"robot installed in {installed} (v000001.bundle, ...)",
            "demo: to watch it from another terminal while it runs:",
            f"  {cvarl} fleet status -c {paths.trainer_toml}",
            f"  {cvarl} model list -c {paths.trainer_toml}",
            f"  {cvarl} view --connect {endpoint}",
        ]
    )


def _robot_toml(paths: DemoPaths, robot: str, endpoint: str, seed: int) -> str:
    state = paths.state / robot
    return f"""# Robot {robot} of the demo fleet ({ROBOTS[robot]}); see deploy/robots/r1.toml.
robot = "{robot}"

[camera]
source = "sim"
sim_socket = "{paths.run_dir / (robot + ".sock")}"
stall_timeout_ms = 10000.0   # lockstep: a frame waits for the other robot too

[link]
port = "{paths.run_dir / (robot + ".tty")}"
ttl_ms = 1000                # lockstep: a DRIVE outlives a slow step

[zenoh]
connect = ["{endpoint}"]

[models]
dir = "{paths.models(robot)}"
trainer_public_key = "{paths.state / "keys" / "trainer.pub"}"

[spool]
dir = "{state / "spool"}"

[agent]
no_model = "explore"
seed = {seed}
"""


#: Each task's student in the demo (deploy/trainer.toml): its teacher and its view.
_STUDENTS = {"pass": ("hand-coded", "camera"), "shoot": ("sighted", "belief")}


def _students_toml(settings: DemoSettings) -> str:
    """The trainer.toml tables that train each task's robots as a student."""
    return "\n".join(
        f"""[training.by_task.{task}]
learner = "student"
world = "pymunk"
student_teacher = "{teacher}"
student_view = "{view}"
dagger_rounds = {settings.dagger_rounds}
dagger_trials = {settings.dagger_trials}
"""
        for task, (teacher, view) in _STUDENTS.items()
    )


def _trainer_toml(paths: DemoPaths, endpoint: str, settings: DemoSettings) -> str:
    tasks = "\n".join(f'{robot} = "{task}"' for robot, task in TASKS.items())
    return f"""# The demo's trainer; see deploy/trainer.toml for every key.
[store]
path = "{paths.db}"

[keys]
private_key = "{paths.state / "keys" / "trainer.key"}"

[bundles]
dir = "{paths.bundles}"

[zenoh]
connect = ["{endpoint}"]

[refit]
min_samples = {settings.samples}
min_new_samples = 1000000000   # one fit per robot in a demo
check_interval_s = 1.0
gate = "never"                 # registered only: the demo pushes once the exploring
                               # policy's trials are over

[training]
scenario = "fleet"
trial_steps = {settings.trial_steps}
eval_episodes = {settings.sim_eval_episodes}
seed = {settings.seed}

{_students_toml(settings)}
[executor]
workers = 2

[tasks]
{tasks}
"""


def write_configs(paths: DemoPaths, endpoint: str, settings: DemoSettings) -> None:
    """Make the run's state folder afresh: keys and every config."""
    if paths.state.exists():
        shutil.rmtree(paths.state)
    paths.state.mkdir(parents=True)
    paths.logs.mkdir(parents=True, exist_ok=True)
    init_keys(paths.state / "keys")
    paths.trainer_toml.write_text(_trainer_toml(paths, endpoint, settings), encoding="utf-8")
    for i, robot in enumerate(ROBOTS):
        text = _robot_toml(paths, robot, endpoint, settings.seed + i)
        paths.robot_toml(robot).write_text(text, encoding="utf-8")
