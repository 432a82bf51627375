"""The demo's results: the summary table, and ``report.md`` with its plots.

Plots (PNG, beside ``report.md``):

- ``prediction_error.png``: per robot and object, the one-step prediction error of the
  identified model on that robot's own data, as a share of the features' variance
  (normalised MSE; 1 is no better than the mean);
- ``learning_curve.png``: per robot, the greedy policy's success on the validation starts
  at each checkpoint (the best is deployed, marked with a star), and the guided training
  success;
- ``success.png``: pass, goal and pass-and-shoot rates of the exploring and the learned
  policies on the same fleet trials with their Wilson 95% intervals, beside the paper's
  figures;
- ``camera_strip.png``: frames of each robot's camera from the first learned trial, with
  the blobs the onboard extractor found marked on them (:func:`annotate_frame`: the
  view's colours over black outlines, labels white on black) and each frame's robot
  and step.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.cva import identify
from cvarl.offboard.demo.configs import ROBOTS, TASKS, DemoSettings
from cvarl.offboard.learning.scoring import ExplorerPlayer, evaluate
from cvarl.offboard.learning.tasks import TASK_OBJECTS, make_env
from cvarl.offboard.plotting import pyplot
from cvarl.offboard.trainer.commands import format_table
from cvarl.offboard.trainer.dataset import robot_arrays
from cvarl.offboard.trainer.learning import EVAL_SEED_BASE
from cvarl.offboard.trainer.store import Store
from cvarl.offboard.view.scene import BLOB_COLORS
from cvarl.onboard.blobs import BlobExtractor, BlobsConfig
from cvarl.sim.fleet import Fleet, TrialResult
from cvarl.sim.fleet_eval import Rate, score_trials
from cvarl.sim.world import World

__all__ = [
    "PAPER",
    "STRIP_COLOURS",
    "FrameStrip",
    "Summary",
    "annotate_frame",
    "format_summary",
    "kept_checkpoint",
    "summary_json",
    "write_report",
]

#: Uchibe et al. (1998), Table 2: success with CVA states and with the current observation.
PAPER = {"pass": (0.532, 0.098), "shoot": (0.785, 0.102)}
_STRIP_EVERY = 15
_STRIP_FRAMES = 6
#: Each blob kind's mark (BGR): the operator's view's colours (``BLOB_COLORS``, RGB), none
#: of them the colour of the object it marks (a red ball gets magenta, the white line
#: yellow, the yellow plate red, the blue goal cyan), each drawn over a black outline.
STRIP_COLOURS = {kind: (b, g, r) for kind, (r, g, b) in BLOB_COLORS.items()}
_OUTLINE = (0, 0, 0)
_TEXT = (255, 255, 255)
_BALL_MARK_PX = 10


#: The trial figures the demo reports.
FIGURES = ("passed", "goal", "pass_and_shoot")


@dataclass(frozen=True)
class Summary:
    """Everything the table and the report show."""

    settings: DemoSettings
    exploring: list[TrialResult]
    learned: list[TrialResult]
    versions: dict[str, int]
    models: dict[str, dict[str, Any]]
    prediction: dict[str, dict[str, float]]
    elapsed_s: float
    #: The learned bundles' trials in the trainer's simulator (the in-process fleet game,
    #: the same starts): what the trainer's figures predict of the fleet.
    game: list[TrialResult] = field(default_factory=list)

    @classmethod
    def build(
        cls,
        *,
        exploring: list[TrialResult],
        learned: list[TrialResult],
        db: Path,
        versions: Mapping[str, int],
        settings: DemoSettings,
        elapsed_s: float,
        game: list[TrialResult] | None = None,
    ) -> Summary:
        """Gather the figures from the trials and the trainer's store."""
        models, prediction = {}, {}
        with Store(db) as store:
            for i, robot in enumerate(ROBOTS):
                row = store.model(versions[robot])
                evaluation = dict(row.evaluation) if row else {}
                task = row.task if row else TASKS[robot]
                # The exploring policy on the very starts the trainer scored the model on.
                evaluation["exploring_success"] = evaluate(
                    ExplorerPlayer(settings.seed + i),
                    make_env(
                        task, "fleet", max_steps=settings.trial_steps, objects=TASK_OBJECTS[task]
                    ),
                    task,
                    episodes=evaluation.get("episodes", settings.sim_eval_episodes),
                    seed_base=EVAL_SEED_BASE,
                )
                models[robot] = {
                    "version": versions[robot],
                    "task": task,
                    "objects": row.objects if row else {},
                    "training": row.training if row else {},
                    "evaluation": evaluation,
                }
                prediction[robot] = _prediction_errors(store, robot, models[robot]["objects"])
        return cls(
            settings,
            exploring,
            learned,
            dict(versions),
            models,
            prediction,
            elapsed_s,
            list(game or ()),
        )

    def rates(self) -> dict[str, tuple[float, float]]:
        """Per figure: (exploring, learned) rate on the same trials."""
        return {key: (e.rate, l.rate) for key, (e, l) in self.intervals().items()}

    def intervals(self) -> dict[str, tuple[Rate, Rate]]:
        """Per figure: (exploring, learned) with their Wilson 95% intervals."""
        exploring = score_trials(self.exploring, FIGURES)
        learned = score_trials(self.learned, FIGURES)
        return {key: (exploring[key], learned[key]) for key in FIGURES}

    def game_rates(self) -> dict[str, Rate]:
        """Per figure, the learned bundles' rate in the trainer's simulator (none: {})."""
        return score_trials(self.game, FIGURES) if self.game else {}


def _prediction_errors(store: Store, robot: str, objects: Mapping[str, Any]) -> dict[str, float]:
    """One-step normalised MSE of each object's identified model on the robot's data."""
    arrays = robot_arrays(store, robot)
    out = {}
    for name, orders in objects.items():
        y = arrays.y[name]
        model = identify(arrays.u, y, l_max=orders["l"], episode=arrays.episode).model
        predicted = model.predict(arrays.u, y)
        ok = np.isfinite(predicted).all(axis=1) & np.isfinite(y).all(axis=1)
        if ok.sum() < 10:
            continue
        error = ((predicted[ok] - y[ok]) ** 2).mean(axis=0)
        out[name] = float(np.mean(error / np.maximum(y[ok].var(axis=0), 1e-9)))
    return out


def _pct(value: float | None) -> str:
    return "" if value is None else f"{100 * value:.1f}%"


def format_summary(summary: Summary) -> str:
    """Return the summary as text tables."""
    n = len(summary.learned)
    intervals = summary.intervals()
    game = summary.game_rates()
    labels = {"passed": "pass (r1 to r2)", "goal": "goal (r2 shoots)", "pass_and_shoot": "both"}
    paper = {"passed": PAPER["pass"], "goal": PAPER["shoot"]}
    rows = []
    for key, (exploring, learned) in intervals.items():
        cva, current = paper.get(key, (None, None))
        rows.append(
            (
                labels[key],
                str(exploring),
                str(learned),
                "yes" if learned.apart_from(exploring) else "no",
                str(game[key]) if game else "",
                _pct(cva),
                _pct(current),
            )
        )
    table = format_table(
        (
            "fleet trials",
            "exploring (95%)",
            "learned (95%)",
            "apart",
            "learned in sim",
            "paper CVA",
            "paper current",
        ),
        rows,
    )
    sim_rows = []
    for robot, model in summary.models.items():
        evaluation = model["evaluation"]
        sim_rows.append(
            (
                robot,
                model["task"],
                f"v{model['version']}",
                _pct(evaluation.get("exploring_success")),
                _pct(evaluation.get("success")),
                evaluation.get("episodes", ""),
            )
        )
    sim = format_table(("robot", "task", "model", "exploring", "learned", "starts"), sim_rows)
    return (
        f"\nresults on {n} fleet trials (the same starts for both policies; real agents, "
        f"rendered frames, blobs, serial; Wilson 95% intervals; 'learned in sim': the same "
        f"bundles on the same starts in the trainer's simulator):\n{table}\n\n"
        f"each policy alone in the trainer's simulator (the robot's own models and code; "
        f"the fleet's game with the other robot's hand-coded controller):\n{sim}\n"
        f"(the paper's rows are its separate shooting and passing tasks; a demo's few trials "
        f"are noisy, and its budget is small)\n"
        f"wall time {summary.elapsed_s:.0f} s"
    )


class FrameStrip:
    """Keeps a few frames of each robot's camera, with the extracted blobs drawn on them.

    Args:
        fleet: The fleet whose steps are captured (set ``fleet.on_step = strip.capture``).
    """

    def __init__(self, fleet: Fleet) -> None:
        self.fleet = fleet
        cam = fleet.sim_config.camera
        self._extractor = BlobExtractor(
            BlobsConfig(), width_px=cam.width_px, height_px=cam.height_px
        )
        self.frames: list[list[NDArray[np.uint8]]] = [[] for _ in fleet.config.robots]

    def capture(self, world: World, step: int) -> None:
        """Keep every ``_STRIP_EVERY``-th frame, up to ``_STRIP_FRAMES`` per robot."""
        if step % _STRIP_EVERY or len(self.frames[0]) >= _STRIP_FRAMES:
            return
        for rid, (robot, kept) in enumerate(
            zip(self.fleet.config.robots, self.frames, strict=True)
        ):
            frame = world.render(rid)
            blobs = self._extractor.extract(frame)
            kept.append(annotate_frame(frame, blobs, f"{robot.id} step {step}"))

    def save(self, path: Path) -> bool:
        """Write the strip (one row per robot) as a PNG; False when nothing was captured."""
        if not self.frames[0]:
            return False
        rows = [np.hstack(frames) for frames in self.frames if frames]
        width = min(r.shape[1] for r in rows)
        image = np.vstack([r[:, :width] for r in rows])
        scale = 1600 / image.shape[1]
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        return bool(cv2.imwrite(str(path), image))


def _label(image: NDArray[np.uint8], text: str, x: int, y: int) -> None:
    """Write ``text`` in white on a black box whose bottom-left corner is (x, y)."""
    font, scale, thickness = cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1
    (width, height), base = cv2.getTextSize(text, font, scale, thickness)
    x = int(min(max(x, 0), image.shape[1] - width - 4))
    y = int(min(max(y, height + 4), image.shape[0] - base - 2))
    cv2.rectangle(image, (x, y - height - 4), (x + width + 4, y + base), _OUTLINE, cv2.FILLED)
    cv2.putText(image, text, (x + 2, y - 2), font, scale, _TEXT, thickness, cv2.LINE_AA)


def _stroke(image: NDArray[np.uint8], draw: Any, colour: tuple[int, int, int]) -> None:
    """Draw a mark twice: black and 2 px wider, then in its colour over it."""
    draw(image, _OUTLINE, 4)
    draw(image, colour, 2)


def annotate_frame(
    frame: NDArray[np.uint8], blobs: Mapping[str, NDArray[np.float64]], title: str
) -> NDArray[np.uint8]:
    """Return a copy of a camera frame with its blobs marked and ``title`` in its corner.

    Each blob is marked as the operator's view marks it, in :data:`STRIP_COLOURS` over a
    black outline, and labelled white on black: the ball a circle and cross at its centre,
    the goal its outline, the line its segment, the other robot's plate its box (at the
    frame's middle height: its y is not a feature). A blob the extractor did not find
    (NaN) is not marked.

    Args:
        frame: The camera frame, BGR, shape (H, W, 3).
        blobs: Features by object name (:class:`~cvarl.onboard.blobs.BlobExtractor`), px.
        title: What the frame is, for example ``r1 step 30``, written at its top left.
    """
    image = frame.copy()
    mid_y = image.shape[0] / 2
    for name, y in blobs.items():
        if np.isnan(y).any():
            continue
        colour = STRIP_COLOURS.get(name, (255, 0, 255))
        if name == "ball":
            cx, cy, r = int(y[0]), int(y[1]), _BALL_MARK_PX

            def draw(img: Any, c: Any, t: int, cx: int = cx, cy: int = cy, r: int = r) -> None:
                cv2.circle(img, (cx, cy), r, c, t, cv2.LINE_AA)
                cv2.line(img, (cx - r, cy), (cx + r, cy), c, max(t - 1, 1), cv2.LINE_AA)
                cv2.line(img, (cx, cy - r), (cx, cy + r), c, max(t - 1, 1), cv2.LINE_AA)

            anchor = (cx + r + 2, cy - r)
        elif name == "robot":
            x_c, width, height = y[:3]
            top_left = (int(x_c - width / 2), int(mid_y - height / 2))
            bottom_right = (int(x_c + width / 2), int(mid_y + height / 2))

            def draw(img: Any, c: Any, t: int, a: Any = top_left, b: Any = bottom_right) -> None:
                cv2.rectangle(img, a, b, c, t, cv2.LINE_AA)

            anchor = (top_left[0], top_left[1] - 2)
        else:  # goal corners ul, bl, ur, br: outline ul-bl-br-ur; line: its two ends
            pts = y.reshape(-1, 2)
            if name == "goal" and len(pts) == 4:
                pts = pts[[0, 1, 3, 2]]
            poly = [np.round(pts).astype(np.int32)]
            closed = name == "goal"

            def draw(img: Any, c: Any, t: int, poly: Any = poly, closed: bool = closed) -> None:
                cv2.polylines(img, poly, closed, c, t, cv2.LINE_AA)

            anchor = (int(pts[:, 0].min()), int(pts[:, 1].min()) - 4)
        _stroke(image, draw, colour)
        _label(image, name, *anchor)
    _label(image, title, 2, 18)
    return image


def _plot_prediction(summary: Summary, path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    labels, values = [], []
    for robot, errors in summary.prediction.items():
        for name, value in errors.items():
            labels.append(f"{robot} {name}")
            values.append(value)
    ax.bar(labels, values, color="tab:blue")
    ax.set_ylabel("one-step NMSE")
    ax.set_title("Prediction error of each robot's identified models")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def kept_checkpoint(training: Mapping[str, Any]) -> dict[str, Any] | None:
    """Return the learning curve's row of the checkpoint that was kept (deployed), or None.

    The trainer names it by ``chosen_restart`` and ``chosen_episodes`` (that restart's
    training episodes at the checkpoint).
    """
    restart, episodes = training.get("chosen_restart", 0), training.get("chosen_episodes")
    for row in training.get("curve", []):
        if row.get("restart", 0) == restart and row["episodes"] == episodes:
            return dict(row)
    return None


def _plot_curves(summary: Summary, path: Path) -> None:
    """Per robot and restart, validation and training success at each checkpoint.

    The kept checkpoint (the one deployed) is a star, labelled with the version. A
    student's curve (``learner = "student"``) is its DAgger rounds' success on their own
    rollouts, the last round's network deployed.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for robot, model in summary.models.items():
        training = model["training"]
        curve = training.get("curve", [])
        if not curve:
            continue
        student = training.get("learner") == "student"
        colour = None
        for restart in sorted({c.get("restart", 0) for c in curve}):
            rows = [c for c in curve if c.get("restart", 0) == restart]
            x = [c["episodes"] for c in rows]
            first = colour is None
            if student:
                label = f"{robot} ({model['task']}), DAgger rounds, own rollouts"
                (line,) = ax.plot(x, [c["train_success"] for c in rows], marker="o", label=label)
                colour = line.get_color()
                continue
            (line,) = ax.plot(
                x,
                [c.get("validation_success", float("nan")) for c in rows],
                marker="o",
                color=colour,
                label=f"{robot} ({model['task']}), greedy, validation starts" if first else None,
            )
            colour = line.get_color()
            ax.plot(
                x,
                [c["train_success"] for c in rows],
                linestyle="--",
                color=colour,
                label=f"{robot}, training (guided)" if first else None,
            )
        kept = kept_checkpoint(training)
        if kept is not None:
            ax.plot(
                [kept["episodes"]],
                [kept["train_success" if student else "validation_success"]],
                marker="*",
                markersize=16,
                markeredgecolor="black",
                color=colour,
                linestyle="none",
                label=f"{robot}: kept checkpoint (v{model['version']}, deployed)",
            )
    ax.set_xlabel("training episodes (simulator)")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax.set_title("Learning curves (star: the checkpoint kept)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_success(summary: Summary, path: Path) -> None:
    """Exploring and learned rates on the fleet trials with their Wilson 95% intervals.

    The paper's figures are drawn beside them without intervals (it gives none).
    """
    intervals = summary.intervals()
    names = {"passed": "pass", "goal": "goal", "pass_and_shoot": "pass and shoot"}
    x = np.arange(len(names))
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    for offset, which, label in ((-0.3, 0, "exploring"), (-0.1, 1, "learned")):
        rates = [intervals[k][which] for k in names]
        values = np.array([r.rate for r in rates])
        low = np.array([r.interval[0] for r in rates])
        high = np.array([r.interval[1] for r in rates])
        ax.bar(x + offset, values, 0.2, label=f"{label} (95% interval)")
        ax.errorbar(
            x + offset,
            values,
            yerr=[np.maximum(values - low, 0.0), np.maximum(high - values, 0.0)],
            fmt="none",
            color="black",
            capsize=3,
        )
    ax.bar(x + 0.1, [PAPER["pass"][0], PAPER["shoot"][0], 0], 0.2, label="paper CVA")
    ax.bar(x + 0.3, [PAPER["pass"][1], PAPER["shoot"][1], 0], 0.2, label="paper current")
    ax.set_xticks(x, list(names.values()))
    ax.set_ylim(0, 1)
    ax.set_ylabel("success rate")
    ax.set_title(f"Fleet trials ({len(summary.learned)} starts each)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def summary_json(summary: Summary) -> dict[str, Any]:
    """Return the figures as plain JSON values (``summary.json`` of the report)."""
    return {
        "trials": len(summary.learned),
        "fleet": {key: {"exploring": e, "learned": l} for key, (e, l) in summary.rates().items()},
        "fleet_intervals": {
            key: {
                "exploring": list(e.interval),
                "learned": list(l.interval),
                "apart": l.apart_from(e),
            }
            for key, (e, l) in summary.intervals().items()
        },
        "game": {key: rate.rate for key, rate in summary.game_rates().items()},
        "robots": {
            robot: {
                "task": model["task"],
                "version": model["version"],
                "sim_success": model["evaluation"].get("success"),
                "sim_exploring_success": model["evaluation"].get("exploring_success"),
                "sim_starts": model["evaluation"].get("episodes"),
                "orders": {
                    name: {
                        "l": o["l"],
                        "n": o["n"],
                        "n_deployed": o["n_deployed"],
                        "at_boundary": o.get("at_boundary", False),
                        "flags": list(o.get("flags", ())),
                    }
                    for name, o in model["objects"].items()
                },
                "prediction_nmse": summary.prediction[robot],
            }
            for robot, model in summary.models.items()
        },
        "paper": {task: {"cva": c, "current": k} for task, (c, k) in PAPER.items()},
        "elapsed_s": summary.elapsed_s,
    }


_EDGES = {"order_at_boundary": "largest n searched", "lag_at_boundary": "largest l searched"}


#: The columns of :func:`identification_row`.
IDENTIFICATION_COLUMNS = ("object", "l", "n (AIC)", "n used", "log|R|", "AIC", "at the edge")


def identification_row(name: str, orders: Mapping[str, Any]) -> tuple[Any, ...]:
    """Return one object's identification as a table row (:data:`IDENTIFICATION_COLUMNS`)."""
    return (
        name,
        orders["l"],
        orders["n"],
        orders["n_deployed"],
        f"{orders['logdet_R']:.2f}",
        f"{orders['aic']:.0f}",
        edge_note(orders) or "-",
    )


def edge_note(orders: Mapping[str, Any]) -> str:
    """Return where an object's chosen order lies at the edge of the search ("" if not).

    AIC's minimum at the largest order or lag searched says the search was cut short
    there: the chosen model may be the edge, not the minimum.
    """
    return ", ".join(_EDGES[kind] for kind in orders.get("flags", ()) if kind in _EDGES)


def write_report(out: Path, summary: Summary, strip: FrameStrip) -> Path:
    """Write ``out/report.md``, ``out/summary.json`` and the plots; return the report's path."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary_json(summary), indent=2) + "\n")
    _plot_prediction(summary, out / "prediction_error.png")
    _plot_curves(summary, out / "learning_curve.png")
    _plot_success(summary, out / "success.png")
    has_strip = strip.save(out / "camera_strip.png")
    ident = []
    for robot, model in summary.models.items():
        for name, o in model["objects"].items():
            nmse = f"{summary.prediction[robot].get(name, float('nan')):.3f}"
            ident.append((robot, *identification_row(name, o), nmse))
    text = [
        "# cvarl demo report",
        "",
        "Two simulated robots, each driven by its own onboard agent process (rendered "
        "camera frames, colour blobs, the serial link to an emulated MCU), stream to the "
        "trainer, which identifies each robot's objects from that robot's data, learns in "
        "the simulator, and pushes signed models back.",
        "",
        "## Results",
        "",
        "```",
        format_summary(summary),
        "```",
        "",
        "![success rates](success.png)",
        "",
        "## Identification (per robot, from its own data)",
        "",
        "```",
        format_table(("robot", *IDENTIFICATION_COLUMNS, "NMSE"), ident),
        "```",
        "",
        "![prediction error](prediction_error.png)",
        "",
        "## Learning",
        "",
        "![learning curves](learning_curve.png)",
        "",
    ]
    if has_strip:
        text += [
            "## What the robots saw",
            "",
            "Top: r1 (passer); bottom: r2 (shooter).",
            "",
            "![camera strip](camera_strip.png)",
            "",
        ]
    path = out / "report.md"
    path.write_text("\n".join(text), encoding="utf-8")
    return path
