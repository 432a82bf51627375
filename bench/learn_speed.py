"""Training speed: the batched world against the pymunk world, with and without a learner.

Figures (shooting, ``cvarl/Shoot-v0``; every speed the median of ``--repeats`` runs, both
paths measured in the same run, the resets of episodes that end within them included):

- Environment only, random actions: the pymunk env through ``gymnasium.make`` (one env),
  and the batched world's vector env (``gymnasium.make_vec(...,
  vectorization_mode="vector_entry_point")``) at N = 1, 64, 1024 and 4096.
- Environment plus learner: tabular one-step Q-learning, epsilon-greedy (0.1), over the
  CVA 3-bin state of ball, goal and line (each identified on exploring data, l <= 2, its
  leading 2 canonical states kept, as the trainer deploys). The pymunk path runs the
  robot's state pipeline (:class:`cvarl.shared.policy.StatePipeline`) and
  :class:`cvarl.offboard.learning.qlearning.SparseQ` step by step; the batched path
  :class:`cvarl.sim.batch_states.BatchStates` and
  :class:`cvarl.offboard.learning.learners.BatchQ`. Same
  estimators, same learner, same settings. ``ratio`` = batched (largest N) / pymunk.
- Peak memory: the resident set of a fresh process running the batched learner at the
  largest N (interpreter, numpy and numba included).
- The hand-coded shooter's success on the same starts in both worlds (``--starts``).

Example:
    .venv/bin/python bench/learn_speed.py --json
    .venv/bin/python bench/learn_speed.py --quick   # under a minute
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import resource
import statistics
import time
from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np

import cvarl.sim  # noqa: F401  (registers the envs)
from cvarl.offboard.cva import fit_cva, identify
from cvarl.offboard.identification.export import estimator_from_model
from cvarl.offboard.learning.batch_tabular import learn
from cvarl.offboard.learning.learners import BatchQ
from cvarl.offboard.learning.qlearning import LearnerConfig, SparseQ
from cvarl.shared.actions import action_vector
from cvarl.shared.bundle import Estimator
from cvarl.shared.policy import StatePipeline
from cvarl.sim.batch_check import explore, play_controller
from cvarl.sim.batch_env import BatchShootEnv
from cvarl.sim.batch_states import BatchStates

OBJECTS = ("ball", "goal", "line")
EPSILON, ALPHA, GAMMA = 0.1, 0.5, 0.99
STATE_DIMS = 2
SIZES = (1, 64, 1024, 4096)
KINDS = ("pymunk", "batched")
LEARNER = (
    "tabular one-step Q-learning, epsilon-greedy 0.1, over the CVA 3-bin state of ball, "
    "goal, line (l <= 2, leading 2 canonical states each)"
)


def estimators(seed: int) -> list[Estimator]:
    """Identify ball, goal and line on exploring data; keep the leading states."""
    u, y, episode = explore("batched", "shoot", 10, 500, seed=seed)
    out = []
    for name in OBJECTS:
        model = identify(u, y[name], l_max=2, episode=episode).model
        if model.n > STATE_DIMS:
            model = fit_cva(u, y[name], l=model.l, n=STATE_DIMS, episode=episode)
        out.append(estimator_from_model(model, object_name=name))
    return out


def pymunk_env(steps: int) -> float:
    """Return env-only steps/s of the pymunk Shoot-v0 under random actions."""
    env = gym.make("cvarl/Shoot-v0")
    actions = np.random.default_rng(0).integers(7, size=steps).tolist()
    env.reset(seed=0)
    start = time.perf_counter()
    for action in actions:
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - start)


def batched_env(n_envs: int, vector_steps: int, threads: int) -> float:
    """Return env-only steps/s of the batched Shoot-v0 with N envs, random actions."""
    envs = gym.make_vec(
        "cvarl/Shoot-v0",
        num_envs=n_envs,
        vectorization_mode="vector_entry_point",
        threads=threads,
    )
    actions = np.random.default_rng(0).integers(7, size=(vector_steps, n_envs))
    envs.reset(seed=0)
    envs.step(actions[0])  # loads the compiled kernels
    start = time.perf_counter()
    for a in actions:
        envs.step(a)
    return n_envs * vector_steps / (time.perf_counter() - start)


def pymunk_learner(ests: Sequence[Estimator], steps: int) -> float:
    """Return steps/s of the pymunk env with the robot's pipeline and SparseQ learning."""
    env = gym.make("cvarl/Shoot-v0")
    pipeline = StatePipeline(ests)
    agent = SparseQ(
        LearnerConfig(n_features=pipeline.n_states, alpha=ALPHA, gamma=GAMMA, epsilon=EPSILON),
        np.random.default_rng(0),
    )
    env.reset(seed=0)
    ys = env.unwrapped.features()
    x = np.array([pipeline.state(ys)])
    start = time.perf_counter()
    for _ in range(steps):
        action, _ = agent.choose(x)
        pipeline.push(action_vector(action), ys)
        _, reward, term, trunc, _ = env.step(action)
        ys = env.unwrapped.features()
        x_next = np.array([pipeline.state(ys)])
        agent.update(x, action, float(reward), 1, None if term else x_next, greedy=True)
        x = x_next
        if term or trunc:
            env.reset()
            pipeline.reset()
            ys = env.unwrapped.features()
            x = np.array([pipeline.state(ys)])
    return steps / (time.perf_counter() - start)


def batched_learner(
    ests: Sequence[Estimator], n_envs: int, vector_steps: int, threads: int = 1
) -> float:
    """Return steps/s of N batched envs with BatchStates and BatchQ learning."""
    envs = BatchShootEnv(num_envs=n_envs, threads=threads)
    states = BatchStates(ests, n_envs)
    q = BatchQ(states.n_states, alpha=ALPHA, gamma=GAMMA, rng=np.random.default_rng(0))
    envs.reset(seed=0)
    start = time.perf_counter()
    learn(envs, states, q, vector_steps, epsilon=EPSILON)
    return n_envs * vector_steps / (time.perf_counter() - start)


def _learner_rss(ests: Sequence[Estimator], n_envs: int, vector_steps: int) -> float:
    batched_learner(ests, n_envs, vector_steps)
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def peak_rss_mb(ests: Sequence[Estimator], n_envs: int, vector_steps: int) -> float:
    """Return the peak resident set (MB) of a fresh process running the batched learner."""
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return float(pool.apply(_learner_rss, (ests, n_envs, vector_steps)))


def success(ends: Sequence[str]) -> float:
    """Return the share of episodes that ended in a goal."""
    return float(np.mean([e == "goal" for e in ends]))


def main(argv: Sequence[str] | None = None) -> int:
    """Measure and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small budgets: under a minute")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--starts", type=int, default=1000, help="shooter starts per world")
    parser.add_argument("--threads", type=int, default=1, help="threads of the kernels")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")
    args = parser.parse_args(argv)
    scale = 0.2 if args.quick else 1.0
    starts = min(args.starts, 200) if args.quick else args.starts

    def median(fn: Callable[[], float]) -> float:
        return statistics.median(fn() for _ in range(args.repeats))

    def vector_steps(n: int) -> int:
        return max(10, int(scale * {1: 3000, 64: 600, 1024: 150, 4096: 60}[n]))

    ests = estimators(seed=50_000)
    env_pymunk = median(lambda: pymunk_env(int(20_000 * scale)))
    env_batched = {
        n: median(lambda n=n: batched_env(n, vector_steps(n), args.threads)) for n in SIZES
    }
    learn_pymunk = median(lambda: pymunk_learner(ests, int(10_000 * scale)))
    learn_batched = {
        n: median(lambda n=n: batched_learner(ests, n, vector_steps(n), args.threads))
        for n in SIZES
    }
    rss = peak_rss_mb(ests, SIZES[-1], vector_steps(SIZES[-1]))
    ceiling = {k: success(play_controller(k, "shoot", starts, seed=60_000)) for k in KINDS}
    top = SIZES[-1]
    n_states = BatchStates(ests, 1).n_states
    print(f"learner measured: {LEARNER}; {n_states} states; kernels on {args.threads} thread(s)")
    print(f"{f'steps/s (median of {args.repeats})':<34}{'env only':>14}{'env + learner':>16}")
    print(f"{'pymunk, 1 env':<34}{env_pymunk:>14.0f}{learn_pymunk:>16.0f}")
    for n in SIZES:
        print(f"{f'batched, N = {n}':<34}{env_batched[n]:>14.0f}{learn_batched[n]:>16.0f}")
    ratio = learn_batched[top] / learn_pymunk
    env_ratio = env_batched[top] / env_pymunk
    print(f"{f'ratio batched N = {top} / pymunk':<34}{env_ratio:>14.1f}{ratio:>16.1f}")
    print(f"peak memory, batched learner at N = {top}: {rss:.0f} MB (whole process)")
    print(
        f"hand-coded shooter on {starts} starts: pymunk {ceiling['pymunk']:.3f}, "
        f"batched {ceiling['batched']:.3f}"
    )
    if args.json:
        figures = {
            "learner": LEARNER,
            "n_states": n_states,
            "threads": args.threads,
            "pymunk_env_steps_per_s": round(env_pymunk),
            "batched_env_steps_per_s": {str(n): round(v) for n, v in env_batched.items()},
            "pymunk_learner_steps_per_s": round(learn_pymunk),
            "batched_learner_steps_per_s": round(learn_batched[top]),
            "batched_learner_steps_per_s_by_n": {
                str(n): round(v) for n, v in learn_batched.items()
            },
            "ratio": round(ratio, 1),
            "env_ratio": round(env_ratio, 1),
            "peak_rss_mb": round(rss),
            "ceiling_starts": starts,
            "ceiling_success_pymunk": ceiling["pymunk"],
            "ceiling_success_batched": ceiling["batched"],
        }
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
