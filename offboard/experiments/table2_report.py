"""Table 2's figures: success rates with 95% intervals, the printed table and the plots.

Two intervals are reported per row: a Wilson score interval over all evaluation episodes
pooled across seeds (``ci95``), and a t interval of the per-seed success rates
(``ci95_seeds``), which also carries the spread between training runs.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy import stats

__all__ = ["PAPER", "format_table", "plot_curves", "summarise", "wilson_interval"]

#: Uchibe et al. (1998), Table 2: success (%) with the current observation and with CVA.
PAPER = {"shoot": {"cva": 0.785, "current": 0.102}, "pass": {"cva": 0.532, "current": 0.098}}
_REFERENCE_ROWS = {"do_nothing": "floor", "random_held": "random", "shooter": "ceiling"}
_REFERENCE_ROWS["passer"] = "ceiling"


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """Return the Wilson score interval of a binomial proportion (95% by default)."""
    if trials == 0:
        return (0.0, 1.0)
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def _seed_interval(rates: Sequence[float]) -> tuple[float, float]:
    if len(rates) < 2:
        return (float("nan"), float("nan"))
    mean = float(np.mean(rates))
    half = stats.t.ppf(0.975, len(rates) - 1) * float(np.std(rates, ddof=1)) / math.sqrt(len(rates))
    return (max(0.0, mean - half), min(1.0, mean + half))


def _row(outcomes: Sequence[bool]) -> dict[str, Any]:
    wins = int(np.sum(outcomes))
    return {
        "success": wins / max(len(outcomes), 1),
        "ci95": list(wilson_interval(wins, len(outcomes))),
        "episodes": len(outcomes),
    }


def summarise(
    jobs: Sequence[Mapping[str, Any]], references: Sequence[Mapping[str, Any]]
) -> dict[str, dict[str, Any]]:
    """Aggregate per task and row: success, intervals, training episodes and wall time."""
    grouped: dict[tuple[str, str], list[Mapping[str, Any]]] = defaultdict(list)
    for job in jobs:
        grouped[(job["task"], job["rep"])].append(job)
    results: dict[str, dict[str, Any]] = defaultdict(dict)
    for (task, rep), runs in grouped.items():
        pooled = [s for run in runs for s in run["greedy"]]
        rates = [float(np.mean(run["greedy"])) for run in runs]
        row = _row(pooled)
        row.update(
            {
                "per_seed": rates,
                "ci95_seeds": list(_seed_interval(rates)),
                "eps_0.05": _row([s for run in runs for s in run["eps"]]),
                "expressible": _row([s for run in runs for s in run["copy"]]),
                "train_episodes": [run["train_episodes"] for run in runs],
                "lessons": [run["lessons"] for run in runs],
                "train_steps": [run["train_steps"] for run in runs],
                "train_s": [round(run["train_s"], 1) for run in runs],
                "difficulty": [run["difficulty"] for run in runs],
                "curve": [run["curve"] for run in runs],
            }
        )
        results[task][rep] = row
    for ref in references:
        row = _row(ref["greedy"])
        row["events"] = ref["events"]
        results[ref["task"]][_REFERENCE_ROWS[ref["name"]]] = row
    for task, paper in PAPER.items():
        if task in results:
            for key, value in paper.items():
                results[task][f"paper_{key}"] = {"success": value}
    return dict(results)


def _pct(value: float) -> str:
    return "   -  " if value != value else f"{100 * value:5.1f}%"


def format_table(results: Mapping[str, Mapping[str, Any]]) -> str:
    """Return Table 2 as text: every row of every task beside the paper's figures."""
    head = (
        f"{'task':<6} {'row':<13} {'success':>8} {'95% CI (pooled)':>17} {'95% CI (seeds)':>17}"
        f" {'eps=0.05':>8} {'copy':>6} {'episodes':>9} {'train s':>8} {'LEM d':>6}"
    )
    lines = [head, "-" * len(head)]
    for task, rows in results.items():
        for name, row in rows.items():
            if name.startswith("paper_"):
                lines.append(
                    f"{task:<6} {name:<13} {_pct(row['success']):>8}   (Uchibe et al. 1998)"
                )
                continue
            lo, hi = row["ci95"]
            slo, shi = row.get("ci95_seeds", (float("nan"), float("nan")))
            eps = row.get("eps_0.05", {}).get("success", float("nan"))
            copy = row.get("expressible", {})
            copy_rate = copy["success"] if copy.get("episodes") else float("nan")
            episodes = row.get("train_episodes")
            train_s = row.get("train_s")
            difficulty = row.get("difficulty")
            lines.append(
                f"{task:<6} {name:<13} {_pct(row['success']):>8} "
                f"{_pct(lo):>8}-{_pct(hi):<8} {_pct(slo):>8}-{_pct(shi):<8} {_pct(eps):>8} "
                f"{_pct(copy_rate):>6} "
                f"{'-' if episodes is None else int(np.mean(episodes)):>9} "
                f"{'-' if train_s is None else round(float(np.sum(train_s))):>8} "
                f"{'-' if difficulty is None else round(float(np.mean(difficulty)), 2):>6}"
            )
    return "\n".join(lines)


def plot_curves(results: Mapping[str, Mapping[str, Any]], path: Path) -> None:
    """Plot greedy success at the default starts against training episodes, per task."""
    tasks = list(results)
    fig, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 4.2), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for name, row in results[task].items():
            curves = row.get("curve") if isinstance(row, Mapping) else None
            if not curves or not curves[0]:
                continue
            length = min(len(c) for c in curves)
            x = np.mean([[p["episodes"] for p in c[:length]] for c in curves], axis=0)
            y = np.mean([[p["success"] for p in c[:length]] for c in curves], axis=0)
            ax.plot(x, 100 * y, marker="o", label=name)
        for key, style in (("paper_cva", "--"), ("paper_current", ":")):
            if key in results[task]:
                ax.axhline(
                    100 * results[task][key]["success"],
                    color="k",
                    ls=style,
                    lw=1,
                    label=f"{key.replace('_', ' ')} (1998)",
                )
        if "ceiling" in results[task]:
            ax.axhline(
                100 * results[task]["ceiling"]["success"],
                color="g",
                ls="-.",
                lw=1,
                label="hand-coded, true state",
            )
        ax.set_title(f"{task}: greedy success at the default starts")
        ax.set_xlabel("training episodes")
        ax.set_ylabel("success (%)")
        ax.set_ylim(0, 100)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
