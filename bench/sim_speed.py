"""Simulator speed: headless env steps/s through gymnasium.make and rendered frames/s.

Headless: ``cvarl/Shoot-v0`` and ``cvarl/Pass-v0`` made by ``gymnasium.make`` (with its
default wrappers), random actions, features only, resets included. Rendered: the learner's
640 x 480 BGR frame of a Pass world (field, lines, goal, ball, the other robot) after each
step. Also the bare pymunk sub-step rate of the same space as the peer. One core; each
figure is the median of ``--repeats`` runs.

Example:
    .venv/bin/python bench/sim_speed.py --steps 20000 --json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import gymnasium as gym
import numpy as np

import cvarl.sim  # noqa: F401  (registers the envs)
from cvarl.sim.collect import collect


def env_steps_per_s(env_id: str, steps: int) -> float:
    """Return headless steps/s of ``env_id`` under random actions."""
    env = gym.make(env_id)
    actions = np.random.default_rng(0).integers(7, size=steps).tolist()
    env.reset(seed=0)
    start = time.perf_counter()
    for i, action in enumerate(actions):
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            env.reset(seed=i)
    return steps / (time.perf_counter() - start)


def render_fps(frames: int) -> float:
    """Return rendered 640 x 480 frames/s (render only, the world stepped between)."""
    env = gym.make("cvarl/Pass-v0", render_mode="rgb_array")
    env.reset(seed=1)
    world = env.unwrapped.world
    elapsed = 0.0
    for i in range(frames):
        _, _, term, trunc, _ = env.step(i % 7)
        if term or trunc:
            env.reset(seed=i)
        start = time.perf_counter()
        world.render(0)
        elapsed += time.perf_counter() - start
    return frames / elapsed


def pymunk_substeps_per_s(steps: int) -> float:
    """Return bare pymunk sub-steps/s of the Pass world's space (the peer)."""
    env = gym.make("cvarl/Pass-v0")
    env.reset(seed=0)
    space = env.unwrapped.world.space
    start = time.perf_counter()
    for _ in range(steps):
        space.step(1 / 90)
    return steps / (time.perf_counter() - start)


def collect_steps_per_s(steps: int) -> float:
    """Return :func:`cvarl.sim.collect.collect` rows/s with a random-walk robot."""
    start = time.perf_counter()
    collect(steps, seed=0, other="random_walk")
    return steps / (time.perf_counter() - start)


def main() -> int:
    """Measure and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true", help="end with one JSON line")
    parser.add_argument("--quick", action="store_true", help="2,000 steps, 200 frames, once")
    args = parser.parse_args()
    if args.quick:
        args.steps, args.frames, args.repeats = 2000, 200, 1

    def median(fn, n: int) -> float:
        return statistics.median(fn(n) for _ in range(args.repeats))

    shoot = median(lambda n: env_steps_per_s("cvarl/Shoot-v0", n), args.steps)
    passing = median(lambda n: env_steps_per_s("cvarl/Pass-v0", n), args.steps)
    fps = median(render_fps, args.frames)
    peer = median(pymunk_substeps_per_s, args.steps)
    rows = median(collect_steps_per_s, args.steps)
    figures = {
        "steps_per_s": round(shoot),
        "pass_steps_per_s": round(passing),
        "render_fps": round(fps),
        "collect_rows_per_s": round(rows),
        "pymunk_substeps_per_s": round(peer),
    }
    print(f"{'figure':<40}{'median':>12}{'goal':>10}")
    print(f"{'Shoot-v0 headless steps/s (gym.make)':<40}{shoot:>12.0f}{20000:>10}")
    print(f"{'Pass-v0 headless steps/s (gym.make)':<40}{passing:>12.0f}{'':>10}")
    print(f"{'rendered 640x480 frames/s':<40}{fps:>12.0f}{500:>10}")
    print(f"{'collect() rows/s, random-walk robot':<40}{rows:>12.0f}{'':>10}")
    print(f"{'peer: bare pymunk sub-steps/s':<40}{peer:>12.0f}{'':>10}")
    print(f"{'ratio Shoot step / pymunk sub-step':<40}{peer / shoot:>12.1f}{'':>10}")
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
