"""Table 1's plots: the ball's prediction (the paper's Figure 5) and chosen orders vs the paper.

Matplotlib with the Agg backend (no display needed); every function writes one PNG.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cvarl.offboard.plotting import pyplot

__all__ = ["plot_ball_prediction", "plot_orders", "plot_sweep"]


def plot_ball_prediction(window: Mapping[str, Any], path: Path, *, hz: float = 30.0) -> None:
    """Plot the ball's one-step prediction error and image trajectory over a window.

    Args:
        window: From :func:`cvarl.offboard.experiments.table1_work.ball_window`.
        path: The PNG to write.
        hz: Control rate, for the time axis label.
    """
    y, y_hat = np.asarray(window["y"]), np.asarray(window["y_hat"])
    steps = np.arange(len(y))
    error = np.hypot(*(y - y_hat).T)
    boundaries = np.flatnonzero(np.diff(np.asarray(window["episode"]))) + 1
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    axes[0].plot(steps, error, color="tab:red", lw=1)
    axes[0].set_ylabel("error |y - y_hat| (px)")
    axes[0].set_title(
        f"ball: one-step prediction, steps {window['t0']}..{window['t0'] + len(y) - 1} "
        f"of N = {window['N']} ({hz:g} Hz)"
    )
    for ax, i, name in ((axes[1], 0, "x_c"), (axes[2], 1, "y_c")):
        ax.plot(steps, y[:, i], color="black", lw=1.2, label="observed")
        ax.plot(steps, y_hat[:, i], color="tab:blue", lw=1, ls="--", label="predicted")
        ax.set_ylabel(f"{name} (px)")
    for ax in axes:
        for k, t in enumerate(window["kicks"]):
            ax.axvline(t, color="tab:orange", lw=1, label="kick" if k == 0 else None)
        for k, t in enumerate(boundaries):
            ax.axvline(t, color="grey", ls=":", lw=1, label="new episode" if k == 0 else None)
    axes[1].legend(loc="upper right", fontsize=8)
    axes[2].set_xlabel("time step (gaps: ball not visible)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_orders(results: Mapping[str, Mapping[str, Any]], path: Path) -> None:
    """Plot the chosen n and l per object and seed beside the paper's, with the +-1 band."""
    rows = list(results)
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    rng = np.random.default_rng(0)
    for ax, key in zip(axes, ("n", "l"), strict=True):
        for i, row in enumerate(rows):
            values = [r[key] for r in results[row]["per_seed"] if r[key] is not None]
            jitter = rng.uniform(-0.12, 0.12, len(values))
            ax.scatter(
                i + jitter,
                values,
                color="tab:blue",
                s=22,
                label="cvarl (per seed)" if i == 0 else None,
                zorder=3,
            )
            paper = results[row]["paper"][key]
            ax.errorbar(
                i,
                paper,
                yerr=1,
                fmt="s",
                color="tab:red",
                capsize=6,
                label="paper +-1" if i == 0 else None,
                zorder=2,
            )
        ax.set_xticks(range(len(rows)), rows, rotation=20)
        ax.set_ylabel(f"chosen {key}")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Table 1: chosen order n and lag l per object")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_sweep(results: Mapping[str, Mapping[str, Any]], path: Path) -> None:
    """Plot the chosen n against the sample count N per object (median and range over seeds)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for row, entry in results.items():
        sweep = {int(N): s["per_seed"] for N, s in entry["sweep"].items()}
        if not sweep:
            continue
        ns = sorted(sweep)
        chosen = [[n for _, n in sweep[N] if n is not None] for N in ns]
        med = [np.median(c) if c else np.nan for c in chosen]
        lo = [min(c) if c else np.nan for c in chosen]
        hi = [max(c) if c else np.nan for c in chosen]
        (line,) = ax.plot(ns, med, marker="o", label=row)
        ax.fill_between(ns, lo, hi, color=line.get_color(), alpha=0.15)
        ax.axhline(entry["paper"]["n"], color=line.get_color(), ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("N (rows collected)")
    ax.set_ylabel("chosen n (dotted: paper)")
    ax.set_title("n* against the sample count")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
