"""Table 1's figures: per-object summaries over seeds, the paper's values, the target checks.

The paper (Uchibe et al. 1998, Table 1) gives l, n, log|R| and AIC per object but not its
sample count or units. With its AIC = N log|R| + 2 lambda(n) (eq. 6-7), each row implies
N = (AIC - 2 lambda) / log|R|, reported as ``implied_N`` (meaningless where log|R| ~ 0).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from cvarl.offboard.identification.criteria import parameter_count
from cvarl.shared.features import feature_count

__all__ = ["PAPER", "check_targets", "format_report", "summarise"]

#: Table 1 of the paper: row -> (l, n, log|R|, AIC, q).
_PAPER_ROWS: dict[str, tuple[int, int, float, float, int]] = {
    "line": (1, 3, -2.14, -800.0, feature_count("line")),
    "goal": (1, 2, -0.001, 121.0, feature_count("goal")),
    "ball": (2, 4, 0.232, 138.0, feature_count("ball")),
    "random_walk": (3, 6, 1.22, 232.0, feature_count("robot")),
    "move_to_ball": (3, 6, -0.463, 79.0, feature_count("robot")),
}
_M = 2
#: "Much better": the random walker's NMSE over the move-to-ball robot's at least this.
MUCH_BETTER_RATIO = 1.5


def _paper_entry(l: int, n: int, logdet: float, aic: float, q: int) -> dict[str, Any]:
    n_params = parameter_count(n, _M, q)
    implied = (aic - 2 * n_params) / logdet if abs(logdet) > 0.01 else None
    return {"l": l, "n": n, "logdet_R": logdet, "aic": aic, "q": q, "implied_N": implied}


PAPER: dict[str, dict[str, Any]] = {k: _paper_entry(*v) for k, v in _PAPER_ROWS.items()}


def _median(records: Sequence[Mapping[str, Any]], key: str) -> float | None:
    values = [r[key] for r in records if r.get(key) is not None and not np.isnan(r[key])]
    return float(np.median(values)) if values else None


def _mode_pair(records: Sequence[Mapping[str, Any]]) -> tuple[int | None, int | None]:
    pairs = [(r["l"], r["n"]) for r in records if r.get("n") is not None]
    if not pairs:
        return None, None
    return Counter(pairs).most_common(1)[0][0]


def _within_one(record: Mapping[str, Any], paper: Mapping[str, Any]) -> bool:
    if record.get("n") is None:
        return False
    return abs(record["l"] - paper["l"]) <= 1 and abs(record["n"] - paper["n"]) <= 1


def summarise(
    records: Mapping[str, Mapping[str, Sequence[Mapping[str, Any]]]],
    sweep: Mapping[str, Mapping[int, Sequence[Mapping[str, Any]]]],
    *,
    n_steps: int,
    units: str,
) -> dict[str, dict[str, Any]]:
    """Build one results entry per object.

    Args:
        records: Row -> option -> per-seed records (from the main sample count).
        sweep: Row -> sample count -> per-seed records of the default option.
        n_steps: The main run's N (rows collected per collection).
        units: The features' units, e.g. ``"px (640x480 image), 30 Hz"``.

    Returns:
        Row -> ``l``, ``n`` (the most frequent pair over seeds), ``logdet_R``, ``aic``,
        ``n_samples``, ``nmse``, ``rel_logdet`` (medians over seeds), ``N``, ``units``,
        ``paper``, ``per_seed``, ``within_1`` (seeds whose l and n are within +-1 of the
        paper's), ``options`` (option -> per-seed (l, n) and the mode) and ``sweep``
        (N -> per-seed (l, n)).
    """
    out: dict[str, dict[str, Any]] = {}
    for row, by_option in records.items():
        per_seed = list(by_option["default"])
        l, n = _mode_pair(per_seed)
        paper = PAPER[row]
        out[row] = {
            "l": l,
            "n": n,
            "logdet_R": _median(per_seed, "logdet_R"),
            "aic": _median(per_seed, "aic"),
            "n_samples": _median(per_seed, "n_samples"),
            "nmse": _median(per_seed, "nmse"),
            "rel_logdet": _median(per_seed, "rel_logdet"),
            "N": n_steps,
            "units": units,
            "paper": paper,
            "per_seed": per_seed,
            "within_1": sum(_within_one(r, paper) for r in per_seed),
            "seeds": len(per_seed),
            "options": {
                option: {
                    "mode": list(_mode_pair(recs)),
                    "per_seed": [[r["l"], r["n"]] for r in recs],
                    "within_1": sum(_within_one(r, paper) for r in recs),
                }
                for option, recs in by_option.items()
            },
            "sweep": {
                str(N): {
                    "per_seed": [[r["l"], r["n"]] for r in recs],
                    "n_samples": _median(recs, "n_samples"),
                    "nmse": _median(recs, "nmse"),
                }
                for N, recs in sorted(sweep.get(row, {}).items())
            },
        }
    return out


def _per_seed_n(entry: Mapping[str, Any], row: str) -> list[int | None]:
    return [r["n"] for r in entry[row]["per_seed"]]


def check_targets(results: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Check the issue's Table 1 targets on the summaries from :func:`summarise`.

    Returns:
        Target name -> ``held`` (bool), ``detail`` (what was measured).
    """
    seeds = min(len(e["per_seed"]) for e in results.values())
    within = {row: f"{e['within_1']}/{e['seeds']}" for row, e in results.items()}
    static = {row: [r["l"] for r in results[row]["per_seed"]] for row in ("goal", "line")}
    ordering = []
    for i in range(seeds):
        n = {row: _per_seed_n(results, row)[i] for row in results}
        if any(v is None for v in n.values()):
            ordering.append(False)
            continue
        robots = min(n["random_walk"], n["move_to_ball"])
        ordering.append(n["goal"] <= n["line"] <= n["ball"] < robots)
    nmse = {row: None if e["nmse"] is None else round(e["nmse"], 5) for row, e in results.items()}
    finite = {k: v for k, v in nmse.items() if v is not None}
    worst = max(finite, key=finite.__getitem__) if finite else None
    rw, mtb = nmse.get("random_walk"), nmse.get("move_to_ball")
    ratio = rw / mtb if rw is not None and mtb else None
    return {
        "within_1_all_seeds": {
            "held": all(e["within_1"] == e["seeds"] for e in results.values()),
            "detail": within,
        },
        "l_1_for_goal_and_line": {
            "held": all(v == 1 for ls in static.values() for v in ls),
            "detail": static,
        },
        "n_goal<=line<=ball<robots": {
            "held": all(ordering),
            "detail": f"{sum(ordering)}/{seeds} seeds",
        },
        "random_walk_predicted_worst": {
            "held": worst == "random_walk",
            "detail": {"worst_by_nmse": worst, "nmse": nmse},
        },
        "move_to_ball_much_better": {
            "held": ratio is not None and ratio >= MUCH_BETTER_RATIO,
            "detail": {
                "nmse_ratio_random_walk_over_move_to_ball": None
                if ratio is None
                else round(ratio, 3),
                "threshold": MUCH_BETTER_RATIO,
            },
        },
    }


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _pairs(pairs: Sequence[Sequence[int | None]]) -> str:
    return " ".join("-" if n is None else f"{l}/{n}" for l, n in pairs)


def format_report(
    results: Mapping[str, Mapping[str, Any]],
    checks: Mapping[str, Mapping[str, Any]],
    *,
    header: str,
) -> str:
    """Return Table 1 as text: ours beside the paper's, per-seed pairs, sweep, checks."""
    options = list(next(iter(results.values()))["options"])
    lines = [header, ""]
    lines.append(
        f"{'object':<13}{'l':>3}{'n':>3}{'log|R|':>9}{'AIC':>10}{'samples':>8}{'nmse':>8}"
        f" | {'paper l':>7}{'n':>3}{'log|R|':>8}{'AIC':>6}{'N*':>6} | +-1"
    )
    for row, e in results.items():
        p = e["paper"]
        lines.append(
            f"{row:<13}{_fmt(e['l'], 'd'):>3}{_fmt(e['n'], 'd'):>3}"
            f"{_fmt(e['logdet_R'], '.3f'):>9}{_fmt(e['aic'], '.0f'):>10}"
            f"{_fmt(e['n_samples'], '.0f'):>8}{_fmt(e['nmse'], '.4f'):>8}"
            f" | {p['l']:>7}{p['n']:>3}{p['logdet_R']:>8.3f}{p['aic']:>6.0f}"
            f"{_fmt(p['implied_N'], '.0f'):>6} | {e['within_1']}/{e['seeds']}"
        )
    lines += ["", "per seed (default option): l/n, log|R|, AIC, samples scored"]
    for row, e in results.items():
        cells = "  ".join(
            "-"
            if r.get("n") is None
            else f"{r['l']}/{r['n']} {r['logdet_R']:.2f} {r['aic']:.0f} {r['n_samples']}"
            for r in e["per_seed"]
        )
        lines.append(f"{row:<13} {cells}")
    lines += ["", "chosen l/n per seed, by identification option (+-1 of the paper: seeds):"]
    lines.append(f"{'object':<13}" + "".join(f" | {o:<22}" for o in options))
    for row, e in results.items():
        cells = "".join(
            f" | {_pairs(e['options'][o]['per_seed']):<20} {e['options'][o]['within_1']}"
            for o in options
        )
        lines.append(f"{row:<13}{cells}")
    sweep_ns = sorted({int(N) for e in results.values() for N in e["sweep"]})
    if sweep_ns:
        lines += [
            "",
            "n* with N (default option; l/n per seed; N = rows collected, s = median "
            "samples scored):",
        ]
        lines.append(f"{'object':<13}" + "".join(f" | N={N:<30}" for N in sweep_ns))
        for row, e in results.items():
            cells = ""
            for N in sweep_ns:
                entry = e["sweep"].get(str(N), {})
                scored = _fmt(entry.get("n_samples"), ".0f")
                text = f"{_pairs(entry.get('per_seed', []))} s={scored}"
                cells += f" | {text:<32}"
            lines.append(f"{row:<13}{cells}")
    lines += ["", "targets:"]
    for name, check in checks.items():
        verdict = "held" if check["held"] else "NOT held"
        lines.append(f"  {name:<30} {verdict:<9} {check['detail']}")
    return "\n".join(lines)
