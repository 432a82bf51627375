"""The ``cvarl sim`` commands: collect identification data, render a frame, score a policy.

Examples:
    cvarl sim collect --steps 20000 --seed 0 --other move_to_ball --out runs/ball.npz
    cvarl sim render --env cvarl/Pass-v0 --seed 3 --out frame.png
    cvarl sim score --env cvarl/Shoot-v0 --policy shooter --episodes 500
    cvarl sim view --env cvarl/Pass-v0 --policy passer --seed 3 --out pass.mp4
    cvarl sim fleet --config fleet.toml --trials 10
    cvarl sim fleet-eval --passer hand-coded --shooter runs/r2.bundle --trials 100
    cvarl sim fleet-eval --shooter planner --trials 20
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import threading
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
from tqdm import tqdm

import cvarl.sim  # noqa: F401  (registers the envs)
from cvarl.shared.cli_args import SEED, float_in, int_at_least
from cvarl.shared.config import load_toml
from cvarl.shared.errors import ConfigError, UsageError
from cvarl.sim.behaviors import BEHAVIORS, make_behavior
from cvarl.sim.collect import collect
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet import Fleet, load_fleet_config
from cvarl.sim.fleet_eval import PLAYER_KINDS, make_player, play_trials, score_trials
from cvarl.sim.view import record_episode, write_episode

__all__ = ["register"]

logger = logging.getLogger(__name__)

ENV_IDS = ("cvarl/Shoot-v0", "cvarl/Pass-v0")


def _config(args: argparse.Namespace) -> SimConfig:
    return load_toml(args.config, SimConfig) if args.config else SimConfig()


def _collect(args: argparse.Namespace) -> int:
    lo, hi = args.hold
    if lo > hi:
        raise UsageError(f"--hold {lo} {hi}: expected LO <= HI")
    other = None if args.other == "none" else args.other
    data = collect(
        args.steps, seed=args.seed, other=other, hold_steps=tuple(args.hold), config=_config(args)
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    data.save(args.out)
    seen = ", ".join(f"{k} {100 * (~np.isnan(v[:, 0])).mean():.0f}%" for k, v in data.y.items())
    print(f"{args.out}: {args.steps} rows, {data.episode[-1] + 1} episodes; visible: {seen}")
    return 0


def _render(args: argparse.Namespace) -> int:
    env = gym.make(args.env, config=_config(args), render_mode="rgb_array")
    env.reset(seed=args.seed)
    ended = ""
    for step in range(args.steps):
        _, _, term, trunc, info = env.step(3)
        if term or trunc:
            ended = f" at step {step + 1}: the episode ended ({info['event']})"
            break
    if not cv2.imwrite(str(args.out), env.render()):
        raise ConfigError(f"--out {args.out}: OpenCV could not write it; use a .png path")
    print(f"{args.out}: {args.env} seed {args.seed}, the learner's camera{ended}")
    return 0


def _score(args: argparse.Namespace) -> int:
    config = _config(args)
    env = gym.make(args.env, config=config)
    policy = make_behavior(args.policy, config)
    events: dict[str, int] = {}
    total = 0.0
    for seed in range(args.seed, args.seed + args.episodes):
        _, info = env.reset(seed=seed, options={"difficulty": args.difficulty})
        policy.reset(seed)
        while True:
            _, reward, term, trunc, info = env.step(policy.act(info))
            total += float(reward)
            if term or trunc:
                break
        events[str(info["event"])] = events.get(str(info["event"]), 0) + 1
    print(f"{args.policy} on {args.env}, {args.episodes} episodes, difficulty {args.difficulty}")
    for event, count in sorted(events.items()):
        print(f"  {event:<10}{count:>6}  {100 * count / args.episodes:5.1f}%")
    print(f"  mean return {total / args.episodes:.3f}")
    return 0


def _view(args: argparse.Namespace) -> int:
    config = _config(args)
    env = gym.make(args.env, config=config)
    rows, event = record_episode(env, make_behavior(args.policy, config), args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_episode(rows, args.out, fps=config.physics.control_hz, every=args.every)
    print(
        f"{args.out}: {args.env} seed {args.seed}, {args.policy}, {len(rows) - 1} steps, "
        f"ended by {event}"
    )
    return 0


def _fleet(args: argparse.Namespace) -> int:
    fleet_config = load_fleet_config(args.config)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with Fleet(fleet_config) as fleet:
        seed = args.seed
        done = 0
        while not stop.is_set() and (args.trials == 0 or done < args.trials):
            (result,) = fleet.run_trials(range(seed, seed + 1))
            print(
                f"trial {done + 1} (seed {seed}): {result.steps} steps, pass "
                f"{'yes' if result.passed else 'no'}, goal {'yes' if result.goal else 'no'}"
            )
            seed += 1
            done += 1
    return 0


def _fleet_eval(args: argparse.Namespace) -> int:
    config = _config(args)
    steps = args.trial_steps
    passer = make_player(args.passer, "passer", config, seed=args.seed, trial_steps=steps)
    shooter = make_player(args.shooter, "shooter", config, seed=args.seed + 1, trial_steps=steps)
    seeds = range(args.seed, args.seed + args.trials)
    with tqdm(total=args.trials, desc="fleet trials", unit="trial", leave=False) as bar:
        results = []
        for seed in seeds:
            results += play_trials(
                passer, shooter, [seed], config=config, trial_steps=args.trial_steps
            )
            bar.update()
    rates = score_trials(results)
    print(
        f"fleet game, {args.trials} trials from seed {args.seed} ({args.trial_steps} steps): "
        f"passer {args.passer}, shooter {args.shooter}"
    )
    print(f"  {'':<8}{'rate':>7}  95% interval (Wilson)")
    for name, rate in rates.items():
        lo, hi = rate.interval
        print(f"  {name:<8}{rate.rate:>7.1%}  {lo:.1%}-{hi:.1%}  ({rate.successes}/{rate.trials})")
    if args.json:
        figures = {
            name: {"rate": r.rate, "low": r.interval[0], "high": r.interval[1]}
            for name, r in rates.items()
        }
        print(json.dumps({"trials": args.trials, **figures}))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``cvarl sim collect|render|score|view|fleet|fleet-eval`` to the ``cvarl`` parser."""
    sim = subparsers.add_parser(
        "sim",
        help="the simulated soccer world",
        description="The simulated soccer world: collect identification data, render and "
        "score episodes, view them, run the simulated fleet and its in-process trials.",
    )
    sim_sub = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND", required=True)

    def add(name: str, help_text: str) -> argparse.ArgumentParser:
        parser = sim_sub.add_parser(
            name, help=help_text, description=help_text[0].upper() + help_text[1:] + "."
        )
        parser.add_argument("-c", "--config", type=Path, help="a SimConfig TOML file")
        parser.add_argument("--seed", type=SEED, default=0, help="start seed (default 0)")
        return parser

    p = add("collect", "record (u, y) of a learner exploring with held random actions")
    p.add_argument("--steps", type=int_at_least(1), default=20000, help="rows to record")
    p.add_argument(
        "--other",
        default="random_walk",
        choices=[*sorted(BEHAVIORS), "none"],
        help="the other robot's scripted behaviour, or none for no other robot",
    )
    p.add_argument(
        "--hold",
        type=int_at_least(1),
        nargs=2,
        default=(3, 15),
        metavar=("LO", "HI"),
        help="each random action is held LO..HI steps (default 3 15)",
    )
    p.add_argument("--out", type=Path, required=True, help="the .npz file to write")
    p.set_defaults(handler=_collect)

    p = add("render", "write the learner's camera frame (PNG) of an env's start")
    p.add_argument("--env", default=ENV_IDS[0], choices=ENV_IDS, help="the Gymnasium env")
    p.add_argument(
        "--steps",
        type=int_at_least(0),
        default=0,
        help="steps of 'stop' before rendering; past the episode's end (goal, out, or "
        "env.max_steps) the frame is the last one and the output says at which step",
    )
    p.add_argument("--out", type=Path, required=True, help="the PNG file to write")
    p.set_defaults(handler=_render)

    p = add("score", "score a scripted policy on an env's seeded starts")
    p.add_argument("--env", default=ENV_IDS[0], choices=ENV_IDS, help="the Gymnasium env")
    p.add_argument(
        "--policy", default="shooter", choices=sorted(BEHAVIORS), help="the scripted policy played"
    )
    p.add_argument("--episodes", type=int_at_least(1), default=100, help="starts scored")
    p.add_argument(
        "--difficulty",
        type=float_in(0, 1),
        default=1.0,
        help="0: easy starts near the goal or receiver, 1: the default task (default 1)",
    )
    p.set_defaults(handler=_score)

    p = add("view", "write an episode of a scripted policy as MP4 or a PNG strip")
    p.add_argument("--env", default=ENV_IDS[1], choices=ENV_IDS, help="the Gymnasium env")
    p.add_argument(
        "--policy", default="passer", choices=sorted(BEHAVIORS), help="the scripted policy played"
    )
    p.add_argument(
        "--every", type=int_at_least(1), default=15, help="PNG: one row every this many steps"
    )
    p.add_argument("--out", type=Path, required=True, help="an .mp4 or .png path")
    p.set_defaults(handler=_view)

    fleet = sim_sub.add_parser(
        "fleet",
        help="run the simulated fleet: a passer and a shooter, each its own onboard agent",
        description="Run trials of the two-robot task with each robot's agent "
        "(cvarl onboard) as a child process, until SIGTERM or --trials.",
    )
    fleet.add_argument(
        "--config", "-c", required=True, help="the fleet's TOML (example: deploy/sim/fleet.toml)"
    )
    fleet.add_argument(
        "--trials", type=int_at_least(0), default=0, help="stop after this many (0: never)"
    )
    fleet.add_argument("--seed", type=SEED, default=0, help="first trial's start seed")
    fleet.set_defaults(handler=_fleet)

    p = add("fleet-eval", "score a passer and a shooter on the fleet's trials, in one process")
    p.description = (
        "Play the fleet's trials (its start draw, world and referee) in lockstep in this "
        "process, each robot a model bundle on its own camera features, the hand-coded "
        "controller or the planning teacher on true state, the hand-coded shooter told only "
        "what its camera has shown (sighted), or the exploring policy; print "
        "passes and goals with Wilson 95% intervals. The trial seeds are SEED .. SEED + TRIALS - 1."
    )
    player_help = f"one of {', '.join(PLAYER_KINDS)}, or a model bundle file"
    p.add_argument("--passer", default="hand-coded", help=f"the passer: {player_help}")
    p.add_argument("--shooter", default="hand-coded", help=f"the shooter: {player_help}")
    p.add_argument("--trials", type=int_at_least(1), default=100, help="trials (default 100)")
    p.add_argument(
        "--trial-steps", type=int_at_least(1), default=450, help="steps before a timeout"
    )
    p.add_argument("--json", action="store_true", help="end with the figures as one JSON line")
    p.set_defaults(handler=_fleet_eval)
