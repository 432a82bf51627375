"""CVA identification, cvarl against the peer SIPPY (``sippy-unipi``): order recovery and speed.

Both fit the same generated systems (:mod:`cvarl.offboard.systems`: stable, minimal, m = 2
inputs in {-1, 0, 1} held for 1..6 steps, q = 8 outputs, white output noise). Each case
draws a true order in 1..``--max-order`` and a noise ratio from {0.01, 0.05, 0.1, 0.2}
(mixed SNR); the (order, noise) pairs are taken in a seeded random order, every pair once
per round, so a budget-capped run still samples all of them evenly.

Per case and size N the script times, on identical data:

- ``cvarl fit_cva``: ``fit_cva(u, y, l=5, k=5)`` with default settings, the full order
  search at a fixed lag (cvarl scores every n in 1..min(l(m+q), kq) = 40, a wider range
  than SIPPY's), by the default ``scoring="held_out"`` (R(n) from 5 contiguous held-out
  time blocks);
- ``cvarl fit_cva in-sample``: the same call with ``scoring="in_sample"`` (the paper's
  least-squares R; an extra row);
- ``cvarl identify``: ``identify(u, y, l_max=8, criterion="aic")``, the lag search too
  (an extra row; SIPPY has no lag search);
- ``SIPPY CVA``: ``system_identification(y, u, "CVA", IC="AIC", SS_f=5,
  SS_orders=[1, max_order])``. SIPPY's OLSims uses one horizon f for past and future
  (f = l = k = 5) and caps the order at f, so at f = 5 it cannot pick n > 5; recovery is
  reported over all cases and over the cases with true order <= f. SIPPY refits and
  simulates the model for every n and scores the simulation error.

Recovery is exact order (chosen n == true n). Times are wall seconds of one call, median
over cases; the ratio is SIPPY / cvarl (fit_cva). Each size stops adding cases once its
wall time passes ``--budget-s`` (at least ``--min-cases`` run); the table says how many ran.
SIPPY's own prints go to a buffer, not to stdout.

Both run with default settings: this script sets no thread variables. cvarl limits BLAS
to the thread count fastest for the problem's size by itself (``blas_threads="auto"``:
one thread at these sizes; :mod:`cvarl.offboard.identification.threads`); SIPPY runs
with whatever BLAS does by default. The machine is shared, so figures are medians over
cases, and the load average at the start and end of the run is printed (SIPPY's
two-thread BLAS slows far more than cvarl under load, which inflates the ratio). Goal
(issue 42): the full order search (``fit_cva``, default held-out scoring) >= 100x faster
than SIPPY at q = 8, N = 1e4, median of 5 cases, in the same run.

Example:
    .venv/bin/python bench/sysid_vs_peer.py --sizes 10000 --cases 5 --min-cases 5 --json
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from cvarl.offboard.cva import fit_cva, identify
from cvarl.offboard.systems import held_random_inputs, random_system, simulate

NOISE_RATIOS = (0.01, 0.05, 0.1, 0.2)
METHODS = ("cvarl_fit", "cvarl_fit_in_sample", "cvarl_identify", "sippy")
LABELS = {
    "cvarl_fit": "cvarl fit_cva (l=k=5)",
    "cvarl_fit_in_sample": "cvarl fit_cva in-sample",
    "cvarl_identify": "cvarl identify (l<=8)",
    "sippy": "SIPPY CVA+AIC (f=5)",
}


@dataclass
class MethodStats:
    """Chosen orders and fit times of one method at one size."""

    chosen: list[int | None] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    failures: int = 0


@dataclass
class SizeResult:
    """Everything measured at one size N."""

    n_samples: int
    true_orders: list[int] = field(default_factory=list)
    noise_ratios: list[float] = field(default_factory=list)
    stats: dict[str, MethodStats] = field(
        default_factory=lambda: {name: MethodStats() for name in METHODS}
    )


def case_plan(count: int, max_order: int, seed: int) -> list[tuple[int, float]]:
    """Return ``count`` (true order, noise ratio) pairs, each pair once per shuffled round."""
    rng = np.random.default_rng([seed, 0])
    pairs = [(n, r) for n in range(1, max_order + 1) for r in NOISE_RATIOS]
    plan: list[tuple[int, float]] = []
    while len(plan) < count:
        plan.extend(pairs[i] for i in rng.permutation(len(pairs)))
    return plan[:count]


def make_case(
    n_samples: int, order: int, noise_ratio: float, case: int, args: argparse.Namespace
) -> tuple[np.ndarray, np.ndarray]:
    """Generate (u, y), shapes (N, m) and (N, q), for one case, seeded by (seed, N, case)."""
    rng = np.random.default_rng([args.seed, n_samples, case])
    system = random_system(order, args.m, args.q, rng)
    u = held_random_inputs(n_samples, args.m, rng)
    return u, simulate(system, u, rng, noise_ratio=noise_ratio)


def fit_sippy(u: np.ndarray, y: np.ndarray, args: argparse.Namespace) -> int:
    """Run SIPPY's CVA with AIC order selection; return the chosen order."""
    from sippy_unipi import system_identification

    with contextlib.redirect_stdout(io.StringIO()):
        model = system_identification(
            y.T, u.T, "CVA", IC="AIC", SS_f=args.l, SS_orders=[1, args.max_order]
        )
    return int(model.n)


def fitters(args: argparse.Namespace) -> dict[str, Callable[[np.ndarray, np.ndarray], int]]:
    """The identification calls, each returning the chosen order."""
    return {
        "cvarl_fit": lambda u, y: fit_cva(u, y, l=args.l, k=args.k).n,
        "cvarl_fit_in_sample": lambda u, y: (
            fit_cva(u, y, l=args.l, k=args.k, scoring="in_sample").n
        ),
        "cvarl_identify": lambda u, y: identify(u, y, l_max=args.l_max, criterion="aic").model.n,
        "sippy": lambda u, y: fit_sippy(u, y, args),
    }


def timed(fit: Callable[[np.ndarray, np.ndarray], int], u: np.ndarray, y: np.ndarray):
    """Call ``fit(u, y)``; return (chosen order or None on an exception, wall seconds)."""
    start = time.perf_counter()
    try:
        chosen: int | None = fit(u, y)
    except Exception as err:  # a failed fit counts as a miss; the count is reported
        print(f"fit failed: {type(err).__name__}: {err}", file=sys.stderr)
        chosen = None
    return chosen, time.perf_counter() - start


def run_size(n_samples: int, args: argparse.Namespace) -> SizeResult:
    """Run cases at one size until ``--cases`` are done or ``--budget-s`` has passed."""
    result = SizeResult(n_samples=n_samples)
    calls = fitters(args)
    start = time.perf_counter()
    plan = case_plan(args.cases, args.max_order, args.seed)
    with tqdm(total=len(plan), desc=f"N={n_samples}", file=sys.stderr, leave=False) as bar:
        for case, (order, noise_ratio) in enumerate(plan):
            if case >= args.min_cases and time.perf_counter() - start > args.budget_s:
                break
            u, y = make_case(n_samples, order, noise_ratio, case, args)
            result.true_orders.append(order)
            result.noise_ratios.append(noise_ratio)
            for name, fit in calls.items():
                chosen, seconds = timed(fit, u, y)
                stats = result.stats[name]
                stats.chosen.append(chosen)
                stats.seconds.append(seconds)
                stats.failures += chosen is None
            bar.update()
    return result


def recovery(result: SizeResult, name: str, max_true: int | None = None) -> float:
    """Fraction of cases (with true order <= max_true, if given) whose order was recovered."""
    pairs = [
        (true, chosen)
        for true, chosen in zip(result.true_orders, result.stats[name].chosen, strict=True)
        if max_true is None or true <= max_true
    ]
    return sum(true == chosen for true, chosen in pairs) / len(pairs) if pairs else float("nan")


def misses(result: SizeResult, name: str) -> tuple[int, int]:
    """Return (over-selected, under-selected) case counts of one method (failures excluded)."""
    pairs = [
        (true, chosen)
        for true, chosen in zip(result.true_orders, result.stats[name].chosen, strict=True)
        if chosen is not None
    ]
    return sum(c > t for t, c in pairs), sum(c < t for t, c in pairs)


def figures(result: SizeResult, args: argparse.Namespace) -> dict[str, float | int]:
    """The JSON figures of one size."""
    medians = {name: statistics.median(s.seconds) for name, s in result.stats.items()}
    return {
        "cases": len(result.true_orders),
        "cvarl_recovery": recovery(result, "cvarl_fit"),
        "sippy_recovery": recovery(result, "sippy"),
        "cvarl_identify_recovery": recovery(result, "cvarl_identify"),
        "cvarl_in_sample_recovery": recovery(result, "cvarl_fit_in_sample"),
        "cvarl_in_sample_recovery_true_n_le_f": recovery(result, "cvarl_fit_in_sample", args.l),
        "cvarl_recovery_true_n_le_f": recovery(result, "cvarl_fit", args.l),
        "sippy_recovery_true_n_le_f": recovery(result, "sippy", args.l),
        "cvarl_median_s": medians["cvarl_fit"],
        "sippy_median_s": medians["sippy"],
        "cvarl_identify_median_s": medians["cvarl_identify"],
        "cvarl_in_sample_median_s": medians["cvarl_fit_in_sample"],
        "speed_ratio": medians["sippy"] / medians["cvarl_fit"],
        "speed_ratio_in_sample": medians["sippy"] / medians["cvarl_fit_in_sample"],
        "speed_ratio_identify": medians["sippy"] / medians["cvarl_identify"],
        "cvarl_over_under": misses(result, "cvarl_fit"),
        "cvarl_in_sample_over_under": misses(result, "cvarl_fit_in_sample"),
        "sippy_over_under": misses(result, "sippy"),
        "sippy_failures": result.stats["sippy"].failures,
        "cvarl_failures": result.stats["cvarl_fit"].failures,
        "cvarl_in_sample_failures": result.stats["cvarl_fit_in_sample"].failures,
    }


def format_table(results: list[SizeResult], args: argparse.Namespace) -> str:
    """The readable table: one row per (N, method)."""
    head = (
        f"{'N':>7} {'cases':>5}  {'method':<25} {'recovery':>8} {f'rec n<={args.l}':>9} "
        f"{'over/under':>10} {'median s':>9} {'SIPPY/this':>10} {'failed':>6}"
    )
    lines = [head, "-" * len(head)]
    for result in results:
        sippy_s = statistics.median(result.stats["sippy"].seconds)
        for name in METHODS:
            stats = result.stats[name]
            median_s = statistics.median(stats.seconds)
            ratio = "" if name == "sippy" else f"{sippy_s / median_s:.1f}x"
            over, under = misses(result, name)
            lines.append(
                f"{result.n_samples:>7} {len(result.true_orders):>5}  {LABELS[name]:<25} "
                f"{recovery(result, name):>8.0%} {recovery(result, name, args.l):>9.0%} "
                f"{f'{over}/{under}':>10} "
                f"{median_s:>9.4f} {ratio:>10} {stats.failures:>6}"
            )
    return "\n".join(lines)


def _loads(loads: tuple[float, float, float]) -> str:
    return ", ".join(f"{value:.2f}" for value in loads)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Parse the command line."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    parser.add_argument("--cases", type=int, default=32, help="most cases per size")
    parser.add_argument("--min-cases", type=int, default=3, help="cases run despite the budget")
    parser.add_argument(
        "--budget-s", type=float, default=70.0, help="wall seconds per size before stopping"
    )
    parser.add_argument("--max-order", type=int, default=8, help="true orders drawn in 1..this")
    parser.add_argument("--l", type=int, default=5, help="past horizon (SIPPY's SS_f)")
    parser.add_argument("--k", type=int, default=5, help="future horizon of cvarl's fit_cva")
    parser.add_argument("--l-max", type=int, default=8, help="cvarl identify's largest lag")
    parser.add_argument("--q", type=int, default=8, help="outputs")
    parser.add_argument("--m", type=int, default=2, help="inputs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    parser.add_argument("--quick", action="store_true", help="N = 1000 only, 3 cases, l_max 4")
    args = parser.parse_args(argv)
    if args.quick:
        args.sizes, args.cases, args.min_cases, args.l_max = [1000], 3, 3, 4
    if args.cases < 1 or args.min_cases < 1 or min(args.sizes) < 1:
        parser.error("--cases, --min-cases and --sizes must be >= 1")
    return args


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table (and the JSON line with ``--json``)."""
    args = parse_args(argv)
    load_start = os.getloadavg()
    warm_u, warm_y = make_case(1000, 2, 0.05, 999_999, args)
    for fit in fitters(args).values():  # imports and first-call costs stay out of the timings
        timed(fit, warm_u, warm_y)
    results = [run_size(n_samples, args) for n_samples in args.sizes]
    print(
        f"CVA identification, cvarl vs SIPPY (sippy-unipi): m={args.m}, q={args.q}, "
        f"l=k={args.l}, true orders 1..{args.max_order}, noise ratio in {NOISE_RATIOS}, "
        "default settings (no thread variables set)"
    )
    print(format_table(results, args))
    load_end = os.getloadavg()
    print(
        f"load average (1, 5, 15 min) at start {_loads(load_start)}, at end {_loads(load_end)} "
        f"on {os.cpu_count()} CPUs"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "m": args.m,
                    "q": args.q,
                    "l": args.l,
                    "k": args.k,
                    "max_order": args.max_order,
                    "per_n": {str(r.n_samples): figures(r, args) for r in results},
                    "load_average_start": list(load_start),
                    "load_average_end": list(load_end),
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
