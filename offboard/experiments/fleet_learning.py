"""The fleet's learning judged on the fleet's own trials: what the trainer makes of its data.

``cvarl experiment fleet`` runs the trainer's refit on data the fleet itself streams, and
scores what it learns on the fleet's trials, in one process:

1. **record**: the passer and the shooter explore (random actions held 0.2-1.5 s, the
   agent's default) on the fleet's trials (:func:`~cvarl.sim.fleet_eval.play_trials`'
   world, starts and referee), and each robot's rows are kept as its stream carries them:
   (u, y per object, the action, the referee's reward and end on the row that shows it);
2. **refit** each robot exactly as the trainer daemon does
   (:func:`~cvarl.offboard.trainer.learning.run_refit`): CVA on its own rows, then
   learning in each ``--modes`` (``sim``: the fleet scenario in the simulator; ``offline``:
   the logged transitions and rewards, no simulator);
3. **score** each learned robot on ``--trials`` fleet trials with the other robot's
   hand-coded controller, the learned pair together, and the exploring and hand-coded
   pairs, each rate with its Wilson 95% interval.

Seeds come from the protocol's split (:mod:`~cvarl.offboard.experiments.protocol`): the
``validation`` split for choosing settings, ``test`` for the figures.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from cvarl.offboard.experiments.protocol import SPLITS, Split
from cvarl.offboard.experiments.runs import parallel_map, prepare_run_folder, write_json
from cvarl.offboard.learning.settings import WORLDS
from cvarl.offboard.learning.tasks import TASK_OBJECTS
from cvarl.offboard.plotting import plot_rates
from cvarl.offboard.trainer.commands import format_table
from cvarl.offboard.trainer.learning import TRAIN_MODES, RefitJob, TrainSettings, run_refit
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.bundle import HOLD_RULES, decode_bundle
from cvarl.shared.cli_args import (
    float_above,
    float_at_least,
    float_in,
    int_at_least,
    task_knob,
)
from cvarl.shared.errors import ConfigError, UsageError
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_eval import ExplorerPartner, Rate, make_player, play_trials, score_trials
from cvarl.sim.fleet_game import Partner, PolicyPartner
from cvarl.sim.referee import Call
from cvarl.sim.world import World, features_to_arrays

__all__ = ["FleetData", "add_arguments", "record_exploration", "run"]

#: The robots: world index, id, role and task.
_ROBOTS = ((0, "r1", "passer", "pass"), (1, "r2", "shooter", "shoot"))
_STOP = ACTION_TABLE.index((0, 0))


@dataclass
class FleetData:
    """One robot's rows as its stream carries them.

    Attributes:
        u: Inputs (v, phi) per row, shape (N, 2).
        y: Per object, features per row (NaN rows: not visible).
        episode: Trial per row.
        actions: Action index per row.
        reward: The referee's reward of the step that led to the row's frame.
        terminal: Whether that step ended the trial.
    """

    u: list[tuple[int, int]]
    y: dict[str, list[np.ndarray]]
    episode: list[int]
    actions: list[int]
    reward: list[float]
    terminal: list[bool]

    def job(self, robot: str, task: str, settings: TrainSettings, version: int) -> RefitJob:
        """Return the trainer's refit job on these rows."""
        n = len(self.u)
        return RefitJob(
            robot=robot,
            task=task,
            version=version,
            u=np.asarray(self.u, dtype=np.float64).reshape(n, 2),
            y={name: np.asarray(rows, dtype=np.float64) for name, rows in self.y.items()},
            episode=np.asarray(self.episode, dtype=np.int64),
            reward=np.asarray(self.reward, dtype=np.float64),
            terminal=np.asarray(self.terminal, dtype=bool),
            actions=np.asarray(self.actions, dtype=np.int64),
            settings=settings,
        )


def record_exploration(
    samples: int, seeds: range, *, trial_steps: int, config: SimConfig | None = None
) -> dict[str, FleetData]:
    """Record both robots exploring on fleet trials until each has ``samples`` rows.

    Raises:
        ValueError: If ``seeds`` runs out first.
    """
    data = {
        robot: FleetData([], {name: [] for name in TASK_OBJECTS[task]}, [], [], [], [])
        for _, robot, _, task in _ROBOTS
    }

    def record(
        trial: int, world: World, commands: dict[int, int] | None, calls: list[Call]
    ) -> None:
        for index, robot, _, task in _ROBOTS:
            rows = data[robot]
            action = _STOP if commands is None else commands[index]
            ys = features_to_arrays(world.observe_tuples(index, TASK_OBJECTS[task]))
            rows.u.append(ACTION_TABLE[action])
            rows.actions.append(action)
            rows.episode.append(trial)
            rows.reward.append(sum(c.reward for c in calls if c.robot == index))
            rows.terminal.append(commands is None)
            for name, y in ys.items():
                rows.y[name].append(y)

    def enough() -> bool:
        return min(len(d.u) for d in data.values()) >= samples

    players = [ExplorerPartner(seed=index + 1) for index, *_ in _ROBOTS]
    wanted = (seed for seed in seeds if not enough())
    play_trials(*players, wanted, config=config, trial_steps=trial_steps, on_frame=record)
    if not enough():
        raise ValueError(f"record_exploration: {len(seeds)} trials gave fewer than {samples} rows")
    return data


def _refit(job: RefitJob) -> tuple[str, str, bytes, dict[str, Any]]:
    result = run_refit(job)
    return job.robot, job.settings.mode, result.bundle, {**result.training, "orders": result.orders}


def _by_task_text(by_task: dict[str, dict[str, Any]]) -> str:
    """The per-task knobs as the header names them: ``; pass: learner=student, ...``."""
    return "".join(
        f"; {task}: " + ", ".join(f"{knob}={value}" for knob, value in knobs.items())
        for task, knobs in by_task.items()
    )


def _learned(bundle: bytes, seed: int) -> Partner:
    return PolicyPartner(decode_bundle(bundle), seed=seed)


#: The trainer's knobs the command line sets: (name, type or choices, help).
_SETTINGS_OPTIONS: tuple[tuple[str, Any, str], ...] = (
    ("episodes", int_at_least(1), "sim episodes"),
    ("learner", ("tiles", "tabular"), "sim mode's learner"),
    ("world", WORLDS, "where sim mode trains (the tabular learner needs pymunk)"),
    ("batch_envs", int_at_least(1), "sim mode, batched world: episodes stepped together"),
    ("restarts", int_at_least(1), "sim mode: learners per robot, the best validated kept"),
    (
        "guide_rate",
        float_in(0.0, 1.0),
        "sim mode: share of training decisions from the hand-coded controller (0 with "
        "--imitation-margin 0: from reward alone)",
    ),
    (
        "imitation_margin",
        float_at_least(0.0),
        "sim mode: large-margin loss on the controller's labels (0: off)",
    ),
    (
        "n_step",
        int_at_least(1),
        "sim mode, batched world: decisions an n-step return spans (1: one-step)",
    ),
    ("l_max", int_at_least(1), "largest lag of each object's lag search (frames)"),
    ("tile_width", float_above(0.0), "sim mode, tiles: cell width in canonical-state units"),
    (
        "shaping",
        float_at_least(0.0),
        "sim mode, batched world: potential-based shaping reward per metre (robot to ball, "
        "ball to target) while training; 0: off",
    ),
    (
        "lem",
        bool,
        "sim mode: Learning from Easy Missions (easier starts first: the passer's nearer "
        "the shooter, the shooter's after the pass; harder as the learner succeeds)",
    ),
    (
        "hold_rule",
        HOLD_RULES,
        "sim mode: how the learner holds an action (state: until its state changes, fixed: "
        "exactly --hold-cap-steps frames); the bundle carries it to the robot",
    ),
    (
        "hold_cap_steps",
        int_at_least(1),
        "sim mode: the most frames an action is held (1: re-decide every frame)",
    ),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the experiment's options to ``parser``."""
    parser.add_argument("--out", type=Path, default=Path("runs/fleet"), help="run folder")
    parser.add_argument(
        "--split",
        choices=sorted(SPLITS),
        default="validation",
        help="the fleet starts scored: validation (choosing settings) or test (the figures)",
    )
    parser.add_argument("--samples", type=int_at_least(500), default=6000, help="rows per robot")
    parser.add_argument(
        "--trials", type=int_at_least(1), default=200, help="scored fleet trials per pairing"
    )
    parser.add_argument(
        "--modes",
        nargs="+",
        choices=TRAIN_MODES,
        default=list(TRAIN_MODES),
        help="how the trainer learns: in the simulator on the fitted models, or offline on "
        "the logged data (default: both)",
    )
    defaults = TrainSettings()
    for name, kind, text in _SETTINGS_OPTIONS:
        flag, default = "--" + name.replace("_", "-"), getattr(defaults, name)
        if kind is bool:
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=default, help=text
            )
            continue
        choices = kind if isinstance(kind, tuple) else None
        parser.add_argument(
            flag, type=None if choices else kind, choices=choices, default=default, help=text
        )
    parser.add_argument(
        "--by-task",
        type=task_knob,
        action="append",
        default=[],
        metavar="TASK.KNOB=VALUE",
        help="sim mode: a knob of one task's robots only, as trainer.toml's "
        "[training.by_task.TASK] (a TOML value: pass.lem=true, pass.guide_rate=0); repeatable",
    )
    parser.add_argument(
        "--trial-steps", type=int_at_least(1), default=450, help="steps before a trial times out"
    )
    parser.add_argument("--quick", action="store_true", help="1500 rows, 100 episodes, 40 trials")


def run(args: argparse.Namespace) -> int:
    """Record, refit and score (see the module docstring); print the table."""
    if args.quick:
        args.samples, args.episodes, args.trials = 1500, 100, 40
    split: Split = SPLITS[args.split]
    knobs = {name: getattr(args, name) for name, _, _ in _SETTINGS_OPTIONS}
    by_task: dict[str, dict[str, Any]] = {}
    for task, knob, value in args.by_task:
        by_task.setdefault(task, {})[knob] = value
    knobs["by_task"] = by_task
    try:
        settings = TrainSettings(
            **knobs,
            trial_steps=args.trial_steps,
            validation_episodes=min(200, args.trials),
            eval_episodes=min(200, args.trials),
            seed=split.learner[0],
        )
    except ConfigError as err:  # the options' values together (--by-task's above all)
        raise UsageError(str(err)) from None
    own = ("split", "samples", "trials", "modes", "trial_steps")
    config = {key: getattr(args, key) for key in own} | knobs
    out = prepare_run_folder(args.out, "fleet", config)
    started = time.monotonic()
    data = record_exploration(args.samples, split.identification, trial_steps=args.trial_steps)
    jobs = [
        data[robot].job(robot, task, replace(settings.for_task(task), mode=mode), version=1)
        for mode in args.modes
        for _, robot, _, task in _ROBOTS
    ]
    refits = parallel_map(_refit, jobs, processes=min(2, len(jobs)), desc="refit")
    bundles = {(robot, mode): bundle for robot, mode, bundle, _ in refits}
    seeds = split.evaluation[: args.trials]
    sim_config = SimConfig()

    def hand(role: str) -> Partner:
        return make_player("hand-coded", role, sim_config)

    pairings: dict[str, tuple[Partner, Partner]] = {
        "exploring pair": (ExplorerPartner(1), ExplorerPartner(2)),
        "hand-coded pair": (hand("passer"), hand("shooter")),
    }
    for mode in args.modes:
        passer, shooter = bundles[("r1", mode)], bundles[("r2", mode)]
        pairings[f"{mode}: learned passer, hand-coded shooter"] = (
            _learned(passer, 1),
            hand("shooter"),
        )
        pairings[f"{mode}: hand-coded passer, learned shooter"] = (
            hand("passer"),
            _learned(shooter, 2),
        )
        pairings[f"{mode}: learned pair"] = (_learned(passer, 1), _learned(shooter, 2))
    scores: dict[str, dict[str, Rate]] = {
        name: score_trials(play_trials(p, s, seeds, trial_steps=args.trial_steps))
        for name, (p, s) in pairings.items()
    }
    wall_s = time.monotonic() - started
    rows = [(name, str(r["passed"]), str(r["goal"])) for name, r in scores.items()]
    header = (
        f"fleet learning, {args.split} split: {args.samples} exploring rows per robot, lags "
        f"searched to {args.l_max}, "
        f"{args.episodes} sim episodes ({args.learner}, actions held by the {args.hold_rule} rule "
        f"up to {args.hold_cap_steps} frames){_by_task_text(by_task)}, {args.trials} fleet "
        f"trials per pairing, Wilson 95% intervals; {wall_s:.0f} s"
    )
    text = header + "\n" + format_table(("pairing", "passes", "goals"), rows)
    (out / "fleet.txt").write_text(text + "\n", encoding="utf-8")
    results = {
        name: {
            key: {"rate": r.rate, "low": r.interval[0], "high": r.interval[1], "n": r.trials}
            for key, r in rates.items()
        }
        for name, rates in scores.items()
    }
    training = {f"{robot} {mode}": figures for robot, mode, _, figures in refits}
    write_json(out / "results.json", {"scores": results, "training": training, "wall_s": wall_s})
    plot_rates(
        scores,
        out / "fleet.png",
        xlabel="success on the fleet's trials (Wilson 95% interval)",
        series=("passed", "goal"),
    )
    print(text)
    print(f"\nwrote {out}/results.json, fleet.txt and fleet.png")
    return 0
