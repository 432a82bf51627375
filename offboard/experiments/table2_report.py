"""Table 2's figures: success rates with 95% intervals, the printed table and the plots.

Two intervals are reported per row: a Wilson score interval over all evaluation episodes
pooled across runs (``ci95``), and a t interval of the per-run success rates
(``ci95_runs``; a run is one identification and one training seed), which also carries
the spread between identifications and training seeds.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cvarl.offboard.plotting import pyplot

__all__ = [
    "COMPARED",
    "PAPER",
    "compare",
    "format_table",
    "plot_curves",
    "summarise",
    "wilson_interval",
]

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
    from scipy import stats  # a second to import: only a report's intervals need it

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
    """Aggregate per task and row: success, intervals, the budget and wall time."""
    grouped: dict[tuple[str, str], list[Mapping[str, Any]]] = defaultdict(list)
    for job in jobs:
        grouped[(job["task"], job["row"])].append(job)
    results: dict[str, dict[str, Any]] = defaultdict(dict)
    for (task, name), runs in grouped.items():
        pooled = [s for run in runs for s in run["greedy"]]
        rates = [float(np.mean(run["greedy"])) for run in runs]
        row = _row(pooled)
        row.update(
            {
                "per_run": rates,
                "ci95_runs": list(_seed_interval(rates)),
                "eps_0.05": _row([s for run in runs for s in run["eps"]]),
                "expressible": _row([s for run in runs for s in run["copy"]]),
                "runs": [{"run": run["run"], "seed": run["seed"]} for run in runs],
                "evaluation_starts": [run["evaluation_starts"] for run in runs],
                "chosen_episodes": [run["chosen_episodes"] for run in runs],
            }
        )
        for key in _PER_RUN:
            row[key] = [run[key] for run in runs]
        row["train_s"] = [round(run["train_s"], 1) for run in runs]
        results[task][name] = row
    for ref in references:
        row = _row(ref["greedy"])
        row["events"] = ref["events"]
        results[ref["task"]][_REFERENCE_ROWS[ref["name"]]] = row
    for task, paper in PAPER.items():
        if task in results:
            for key, value in paper.items():
                results[task][f"paper_{key}"] = {"success": value}
    return dict(results)


#: Per-run figures every learner row keeps as lists.
_PER_RUN = (
    "train_episodes",
    "lessons",
    "forest_episodes",
    "teacher_episodes",
    "train_decisions",
    "teacher_decisions",
    "train_steps",
    "difficulty",
    "curve",
)


#: The rows compared, CVA first: from reward alone (the paper's claim), the paper's tabular
#: learner, and the guided learner (an ablation).
COMPARED = (("cva/alone", "current/alone"), ("cva_paper", "current_3bin"), ("cva", "current"))


def compare(rows: Mapping[str, Any], better: str = "cva", worse: str = "current") -> dict[str, Any]:
    """Compare two rows: success ratio, failure ratio, and whether the intervals are apart.

    Args:
        rows: A task's rows (:func:`summarise`).
        better: The row expected to do better.
        worse: The row it is compared with.

    Returns:
        ``{}`` if either row is missing, else the two rows' names, ``success_ratio``
        (better over worse), ``failure_ratio`` (worse's failures over better's) and
        ``apart`` (the intervals over runs do not overlap).
    """
    if better not in rows or worse not in rows:
        return {}
    a, b = rows[better], rows[worse]
    fail_a, fail_b = 1.0 - a["success"], 1.0 - b["success"]
    return {
        "rows": [better, worse],
        "success_ratio": a["success"] / b["success"] if b["success"] else float("inf"),
        "failure_ratio": fail_b / fail_a if fail_a else float("inf"),
        "apart": bool(a["ci95_runs"][0] > b["ci95_runs"][1]),
    }


def _pct(value: float) -> str:
    return "   -  " if value != value else f"{100 * value:5.1f}%"


def _mean(row: Mapping[str, Any], key: str) -> str:
    values = row.get(key)
    return "-" if values is None else str(round(float(np.mean(values))))


def format_table(results: Mapping[str, Mapping[str, Any]]) -> str:
    """Return Table 2 as text: every row of every task beside the paper's figures.

    Columns: greedy success pooled over runs; the t interval over runs; with epsilon 0.05;
    the representation's distilled copy; and the budget per learner, as means over runs:
    environment episodes, of which the teacher drove (forest and lessons), decisions the
    teacher took (forest labels, guided decisions, lessons), training seconds.
    """
    head = (
        f"{'task':<6} {'row':<19} {'success':>8} {'95% CI (runs)':>17} {'eps=0.05':>8}"
        f" {'copy':>6} {'episodes':>9} {'teacher ep':>10} {'teacher dec':>11} {'train s':>8}"
    )
    lines = [head, "-" * len(head)]
    for task, rows in results.items():
        for name, row in rows.items():
            if not isinstance(row, Mapping) or "success" not in row:
                continue
            if name.startswith("paper_"):
                lines.append(
                    f"{task:<6} {name:<19} {_pct(row['success']):>8}   (Uchibe et al. 1998)"
                )
                continue
            lo, hi = row.get("ci95_runs", (float("nan"), float("nan")))
            eps = row.get("eps_0.05", {}).get("success", float("nan"))
            copy = row.get("expressible", {})
            copy_rate = copy["success"] if copy.get("episodes") else float("nan")
            lines.append(
                f"{task:<6} {name:<19} {_pct(row['success']):>8} "
                f"{_pct(lo):>8}-{_pct(hi):<8} {_pct(eps):>8} {_pct(copy_rate):>6} "
                f"{_mean(row, 'train_episodes'):>9} {_mean(row, 'teacher_episodes'):>10} "
                f"{_mean(row, 'teacher_decisions'):>11} {_mean(row, 'train_s'):>8}"
            )
        for name, base in rows.get("identical", {}).items():
            lines.append(f"{task:<6} {name:<19} not run: the tuned {base} row already has it")
        for comparison in rows.get("comparisons", []):
            better, worse = comparison["rows"]
            lines.append(
                f"{task:<6} {better} / {worse}: success x{comparison['success_ratio']:.2f}, "
                f"failures x{comparison['failure_ratio']:.2f} fewer, intervals "
                f"{'apart' if comparison['apart'] else 'overlapping'}"
            )
    return "\n".join(lines)


def plot_curves(results: Mapping[str, Mapping[str, Any]], path: Path) -> None:
    """Plot greedy success at the default starts against training episodes, per task."""
    tasks = list(results)
    plt = pyplot()
    fig, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 4.2), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for name, row in results[task].items():
            curves = row.get("curve") if isinstance(row, Mapping) else None
            if not curves or not curves[0]:
                continue
            length = min(len(c) for c in curves)
            x = np.mean([[p["episodes"] for p in c[:length]] for c in curves], axis=0)
            y = np.mean([[p["validation_success"] for p in c[:length]] for c in curves], axis=0)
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
        ax.set_title(f"{task}: greedy success at the checkpoints (validation starts)")
        ax.set_xscale("log")
        ax.set_xlabel("training episodes (log scale)")
        ax.set_ylabel("success (%)")
        ax.set_ylim(0, 100)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
