"""Command-line subcommands of the offboard side: ``identify``, ``identify-demo``, ``demo``.

Examples:
    cvarl identify data.npz --l-max 8 --criterion aic
    cvarl sim collect --steps 5000 --out runs/ball.npz && cvarl identify runs/ball.npz --object ball
    cvarl identify-demo --order 4 --outputs 4 --seed 1
    cvarl demo --quick
    cvarl experiment table2-tune --out runs/table2-tune
    cvarl experiment table2 --out runs/table2
"""

from __future__ import annotations

import argparse
import logging
import zipfile
from pathlib import Path
from types import ModuleType

import numpy as np

from cvarl.offboard.cva import identify
from cvarl.offboard.demo import run as fleet_demo_run
from cvarl.offboard.experiments import (
    action_rules,
    fleet_learning,
    student_fleet,
    table1,
    table2,
    table2_tune,
)
from cvarl.offboard.identification.criteria import CRITERIA
from cvarl.offboard.identification.flags import DegenerateDataError
from cvarl.offboard.identification.search import DEFAULT_SCORING, LAG_RULES, SCORINGS, VARIANTS
from cvarl.offboard.referee import register as register_referee
from cvarl.offboard.router import register as register_router
from cvarl.offboard.systems import held_random_inputs, random_system, simulate
from cvarl.offboard.trainer.commands import register as register_trainer
from cvarl.offboard.view import live as view_live
from cvarl.shared.cli_args import SEED, float_at_least, int_at_least, int_in
from cvarl.shared.errors import IdentificationError

__all__ = ["register"]

logger = logging.getLogger(__name__)


def _add_identification_options(parser: argparse.ArgumentParser, *, l_max: int) -> None:
    parser.add_argument(
        "--l-max",
        type=int_at_least(1),
        default=l_max,
        help=f"largest lag tried (default {l_max})",
    )
    parser.add_argument("--criterion", choices=CRITERIA, default="aic", help="order criterion")
    parser.add_argument("--lag-rule", choices=LAG_RULES, default="aic", help="lag stop rule")
    parser.add_argument("--variant", choices=VARIANTS, default="larimore", help="CVA variant")
    parser.add_argument(
        "--scoring",
        choices=SCORINGS,
        default=DEFAULT_SCORING,
        help="how R(n) is scored; a held-out fold that is singular falls back to in_sample, "
        "flagged scoring_fallback",
    )
    parser.add_argument(
        "--n-deployed-max",
        type=int_at_least(1),
        metavar="N",
        help="also refit the chosen lag at n = N when the chosen n is larger, as the "
        "trainer's training.state_dims_max does, and print the deployed model's line",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the offboard subcommands to the ``cvarl`` parser."""
    register_router(subparsers)
    register_trainer(subparsers)
    register_referee(subparsers)
    parser = subparsers.add_parser(
        "identify",
        help="identify a CVA model from recorded u, y",
        description="Read arrays u (N, m), y (N, q) and optional episode (N,) from an .npz "
        "file (or u, episode and y_NAME of --object NAME from 'cvarl sim collect') and print "
        "every (l, n, log|R|, criterion) tried, the chosen pair marked, where the lag "
        "search stopped, and every flag: a minimum at the largest order or lag searched, one "
        "episode, a fall back to in-sample scoring, and the refusals (an exact fit, repeated "
        "frames, dependent features), which exit 1.",
    )
    parser.add_argument(
        "data", type=Path, help=".npz with u, y [, episode], or from 'cvarl sim collect'"
    )
    parser.add_argument(
        "--object",
        metavar="NAME",
        help="the object to identify in a 'cvarl sim collect' record (its y_NAME array)",
    )
    _add_identification_options(parser, l_max=8)
    parser.set_defaults(handler=_identify)

    demo = subparsers.add_parser(
        "identify-demo",
        help="identify a generated system of known order and print the table",
        description="Generate data from a random stable system of known order, driven by "
        "held random commands in {-1, 0, 1}, identify it and print the table beside the "
        "true order.",
    )
    demo.add_argument("--order", type=int_in(1, 100), default=4, help="true order (default 4)")
    demo.add_argument(
        "--outputs", type=int_in(1, 100), default=4, help="number of outputs q (default 4)"
    )
    demo.add_argument(
        "--samples", type=int_in(1, 10_000_000), default=5000, help="N (default 5000)"
    )
    demo.add_argument(
        "--noise", type=float_at_least(0), default=0.02, help="noise/signal ratio (default 0.02)"
    )
    demo.add_argument("--seed", type=SEED, default=1, help="system and data seed (default 1)")
    _add_identification_options(demo, l_max=6)
    demo.set_defaults(handler=_demo)

    _add_module(
        subparsers,
        "demo",
        fleet_demo_run,
        "the whole loop: router, trainer and two simulated robots learning to pass and shoot",
    )
    _add_module(
        subparsers,
        "view",
        view_live,
        "every robot's camera, blobs, states, action, Q and telemetry live in a browser",
    )

    experiment = subparsers.add_parser(
        "experiment", help="reproduce the paper's tables", description="The paper's experiments."
    )
    tables = experiment.add_subparsers(dest="experiment", metavar="TABLE", required=True)
    for name, module, text in (
        ("table1", table1, "identify line, goal, ball and two robots (the paper's Table 1)"),
        ("table2", table2, "learn to shoot and to pass per state representation (Table 2)"),
        ("table2-tune", table2_tune, "choose Table 2's settings per row on validation seeds"),
        ("fleet", fleet_learning, "refit on the fleet's own data, score on the fleet's trials"),
        ("action-rules", action_rules, "score the hand-coded controllers held by each action rule"),
        ("student", student_fleet, "copy the planning teacher from the robot's view (DAgger)"),
    ):
        _add_module(tables, name, module, text)


def _add_module(
    subparsers: argparse._SubParsersAction, name: str, module: ModuleType, text: str
) -> None:
    """Add a subcommand that a module runs: its ``add_arguments`` and ``run(args)``.

    The module docstring's first line is the command's description.
    """
    parser = subparsers.add_parser(name, help=text, description=module.__doc__.splitlines()[0])
    module.add_arguments(parser)
    parser.set_defaults(handler=module.run)


def _print_result(args: argparse.Namespace, u, y, episode, true_order: int | None) -> int:
    """Identify and print the table, the choice and every flag; 1 when the data is refused.

    Raises:
        DegenerateDataError: When the data is refused before any table exists.
    """
    try:
        result = identify(
            u,
            y,
            l_max=args.l_max,
            criterion=args.criterion,
            episode=episode,
            lag_rule=args.lag_rule,
            variant=args.variant,
            scoring=args.scoring,
            n_deployed_max=args.n_deployed_max,
        )
    except DegenerateDataError as err:
        if err.result is None:
            raise
        result = err.result
    model = result.model
    print(f"N = {len(u)}, m = {model.m}, q = {model.q}; scored on {result.n_samples} samples")
    print(result.format_table(true_order))
    print(result.describe_choice())
    deployed = result.describe_deployed()
    if deployed is not None:
        print(deployed)
    if true_order is not None:
        verdict = "recovered" if model.n == true_order else "missed"
        print(f"true order {true_order}: {verdict}")
    if result.refusals:
        kinds = ", ".join(flag.kind for flag in result.refusals)
        print(f"refused ({kinds}): no model should be deployed from this data")
        return 1
    return 0


def _load_record(path: Path, object_name: str | None) -> dict[str, np.ndarray]:
    """Read u, y and episode of one object from an .npz record.

    Two layouts are read: ``u``, ``y`` [, ``episode``] (one object), and the output of
    ``cvarl sim collect`` (``u``, ``episode``, ``y_<object>`` per object), where
    ``object_name`` picks the object. Every array must be numeric; nothing is unpickled.

    Raises:
        IdentificationError: Naming the file and what was expected, when it is not a
            readable .npz, lacks an array, names no or an unknown object, or holds a
            non-numeric array.
    """
    expected = (
        "expected an .npz with numeric arrays u (N, m), y (N, q) and optionally episode "
        "(N,), or the output of 'cvarl sim collect' (u, episode, y_<object>) with --object"
    )
    if path.is_file() and not zipfile.is_zipfile(path):
        raise IdentificationError(f"{path}: not an .npz (zip) archive; {expected}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise IdentificationError(f"{path}: not a readable .npz file ({err}); {expected}") from err
    objects = sorted(name[2:] for name in arrays if name.startswith("y_"))
    if object_name is not None:
        if f"y_{object_name}" not in arrays:
            raise IdentificationError(
                f"{path}: --object {object_name}: no array y_{object_name}; objects in the "
                f"file: {objects or 'none'}"
            )
        arrays["y"] = arrays[f"y_{object_name}"]
    elif "y" not in arrays and objects:
        raise IdentificationError(
            f"{path}: holds several objects {objects} (a 'cvarl sim collect' record); pick "
            f"one with --object NAME, e.g. --object {objects[0]}"
        )
    missing = {"u", "y"} - set(arrays)
    if missing:
        raise IdentificationError(
            f"{path}: missing array(s) {sorted(missing)}; {expected}, got {sorted(arrays)}"
        )
    for name in ("u", "y", "episode"):
        if name in arrays and arrays[name].dtype.kind not in "biuf":
            shown = "y_" + object_name if name == "y" and object_name else name
            raise IdentificationError(
                f"{path}: array {shown} has dtype {arrays[name].dtype}, not numbers; {expected}"
            )
    return arrays


def _identify(args: argparse.Namespace) -> int:
    arrays = _load_record(args.data, args.object)
    try:
        return _print_result(args, arrays["u"], arrays["y"], arrays.get("episode"), None)
    except IdentificationError as err:
        raise IdentificationError(f"{args.data}: {err}") from err


def _demo(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(args.seed)
    system = random_system(args.order, 2, args.outputs, rng)
    u = held_random_inputs(args.samples, 2, rng)
    y = simulate(system, u, rng, noise_ratio=args.noise)
    print(f"system: order {args.order}, m = 2 inputs in {{-1, 0, 1}}, q = {args.outputs}")
    return _print_result(args, u, y, None, args.order)
