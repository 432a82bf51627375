"""The trainer side's commands: ``cvarl trainer``, ``cvarl model``, ``cvarl data``, ``cvarl keys``.

Every command but ``keys init`` reads the trainer's TOML config (``--config``, default
/etc/cvarl/trainer.toml) for the store, the bundles and the Zenoh session. The ``model``
commands open a Zenoh session of their own, talk to the robots' model queryables and
record what happened in the store's ``deployments`` table; they exit 1, with the robot's
reason, when a robot is offline, a version unknown or a push or rollback refused.

Examples:
    cvarl keys init /etc/cvarl/keys
    cvarl trainer --config /etc/cvarl/trainer.toml
    cvarl model list --robot r1
    cvarl model push 7 --robot r1
    cvarl model push latest --all
    cvarl model rollback --robot r1 --to 5
    cvarl model status
    cvarl data export --robot r1 --format npz --object ball --out r1-ball.npz
"""

from __future__ import annotations

import argparse
import logging
import signal
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from cvarl.offboard.trainer.config import DEFAULT_CONFIG_PATH, TrainerConfig, load_trainer_config
from cvarl.offboard.trainer.daemon import TrainerDaemon
from cvarl.offboard.trainer.export import EXPORT_FORMATS, export_mcap, export_npz
from cvarl.offboard.trainer.keyfiles import init_keys
from cvarl.offboard.trainer.registry import Registry
from cvarl.offboard.trainer.remote import FleetClient
from cvarl.offboard.trainer.snapshots import SnapshotStore
from cvarl.offboard.trainer.store import Store
from cvarl.shared.cli_args import int_in
from cvarl.shared.errors import CvarlError
from cvarl.shared.keys import Keys
from cvarl.shared.zenoh_config import open_now

__all__ = ["format_table", "register"]

logger = logging.getLogger(__name__)
#: A model version: the store's versions count from 1 and are SQLite integers.
VERSION = int_in(1, 2**63 - 1)


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """Return rows as a plain-text table with aligned columns."""
    cells = [[str(h) for h in headers]] + [["" if c is None else str(c) for c in r] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(line.rstrip() for line in lines)


def _config(args: argparse.Namespace) -> TrainerConfig:
    return load_trainer_config(args.config)


def _store(config: TrainerConfig) -> Store:
    return Store(config.store.path, rules=config.episodes.rules()).open()


def _with_fleet(args: argparse.Namespace, work: Callable[..., int]) -> int:
    """Open the store, a read-only registry and a Zenoh session; run ``work`` with them."""
    config = _config(args)
    store = _store(config)
    try:
        registry = Registry(config.bundles.dir, store, None)
        with open_now(config.zenoh) as session:
            keys = Keys(prefix=config.zenoh.prefix)
            client = FleetClient(session, keys, config.refit.reply_timeout_s)
            return work(store, registry, client)
    finally:
        store.close()


def _pct(value: float | None) -> str:
    return "" if value is None else f"{100 * value:.1f}%"


def _stamp(time_s: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(time_s))


# -- cvarl trainer ------------------------------------------------------------------------


def _trainer(args: argparse.Namespace) -> int:
    daemon = TrainerDaemon(_config(args))
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: daemon.stop())
    daemon.run()
    return 0


# -- cvarl model --------------------------------------------------------------------------


def _model_list(args: argparse.Namespace) -> int:
    config = _config(args)
    store = _store(config)
    try:
        models = store.models(args.robot)
        active = {row.robot: store.active_version(row.robot) for row in models}
        rows = []
        for m in models:
            orders = " ".join(f"{k}:l{o['l']}n{o['n']}" for k, o in m.objects.items())
            rows.append(
                (
                    m.version,
                    m.robot,
                    m.task,
                    m.parent or "",
                    _stamp(m.created_s),
                    orders,
                    _pct(m.success),
                    _pct(m.evaluation.get("active_success")),
                    "*" if active.get(m.robot) == m.version else "",
                    m.sha256[:12],
                )
            )
    finally:
        store.close()
    if not rows:
        print("no models registered" + (f" for robot {args.robot}" if args.robot else ""))
        return 0
    headers = (
        "version",
        "robot",
        "task",
        "parent",
        "created",
        "orders",
        "success",
        "parent success",
        "active",
        "sha256",
    )
    print(format_table(headers, rows))
    return 0


def _push(args: argparse.Namespace) -> int:
    if bool(args.robot) == bool(args.all):
        raise CvarlError("model push: give exactly one of --robot R or --all")

    def work(store: Store, registry: Registry, client: FleetClient) -> int:
        if args.all:
            targets = []
            for robot in sorted({m.robot for m in store.models()}):
                mine = store.models(robot)
                if args.version == "latest":
                    targets.append((robot, mine[-1].version))
                elif any(m.version == int(args.version) for m in mine):
                    targets.append((robot, int(args.version)))
        else:
            version = (
                store.models(args.robot)[-1].version
                if args.version == "latest" and store.models(args.robot)
                else _version(args.version)
            )
            targets = [(args.robot, version)]
        if not targets:
            raise CvarlError(f"model push: no registered model matches {args.version!r}")
        failed, rows = 0, []
        for robot, version in targets:
            try:
                reply = client.push(store, registry, robot, version)
                rows.append((robot, version, "installed", reply.active_version, reply.reason))
            except CvarlError as err:
                failed += 1
                rows.append((robot, version, "refused", "", str(err)))
        print(format_table(("robot", "version", "result", "active", "reason"), rows))
        return 1 if failed else 0

    return _with_fleet(args, work)


def _version(text: str) -> int:
    try:
        return VERSION(text)
    except argparse.ArgumentTypeError as err:
        raise CvarlError(f"model push: VERSION: {err} (or 'latest')") from err


def _rollback(args: argparse.Namespace) -> int:
    def work(store: Store, registry: Registry, client: FleetClient) -> int:
        reply = client.rollback(store, args.robot, args.to)
        print(
            format_table(
                ("robot", "active", "installed", "reason"),
                [(args.robot, reply.active_version, list(reply.versions), reply.reason)],
            )
        )
        return 0

    return _with_fleet(args, work)


def _status(args: argparse.Namespace) -> int:
    def work(store: Store, registry: Registry, client: FleetClient) -> int:
        robots = [args.robot] if args.robot else client.live_robots()
        if not robots:
            print("no robot is online (no liveliness token under the fleet's prefix)")
            return 1
        rows, offline = [], 0
        counters = {r["robot"]: r for r in store.robots()}
        for robot in robots:
            known = counters.get(robot, {})
            recorded = store.active_version(robot)
            try:
                reply = client.status(robot)
                active, versions, state = reply.active_version, list(reply.versions), "online"
            except CvarlError:
                active, versions, state = None, [], "offline"
                offline += 1
            agree = "" if state == "offline" else ("yes" if active == recorded else "NO")
            rows.append(
                (
                    robot,
                    state,
                    active,
                    versions,
                    recorded,
                    agree,
                    known.get("stored", 0),
                    known.get("rejected", 0),
                )
            )
        headers = (
            "robot",
            "state",
            "active",
            "installed",
            "recorded",
            "agree",
            "stored",
            "rejected",
        )
        print(format_table(headers, rows))
        return 1 if offline else 0

    return _with_fleet(args, work)


# -- cvarl data, cvarl keys ---------------------------------------------------------------


def _export(args: argparse.Namespace) -> int:
    config = _config(args)
    out = args.out or Path(f"{args.robot}.{args.format}")
    store = _store(config)
    try:
        if args.format == "npz":
            count = export_npz(store, args.robot, out, object_name=args.object)
            print(f"{out}: {count} samples of robot {args.robot} (npz)")
            return 0
        count, images = _export_mcap(config, store, args, out)
    finally:
        store.close()
    print(f"{out}: {count} samples and {images} camera snapshots of robot {args.robot} (mcap)")
    return 0


def _export_mcap(
    config: TrainerConfig, store: Store, args: argparse.Namespace, out: Path
) -> tuple[int, int]:
    """Write the MCAP export with the robot's snapshots, if the trainer kept any."""
    path = config.snapshots.file(config.store.path)
    if not path.exists():
        return export_mcap(store, args.robot, out, object_name=args.object)
    snapshots = SnapshotStore(path, keep_per_robot=config.snapshots.keep_per_robot).open()
    try:
        return export_mcap(
            store, args.robot, out, object_name=args.object, snapshots=snapshots.rows(args.robot)
        )
    finally:
        snapshots.close()


def _keys_init(args: argparse.Namespace) -> int:
    private_path, public_path = init_keys(args.dir, force=args.force)
    print(f"private key: {private_path} (mode 600; keep it on the trainer)")
    print(f"public key:  {public_path} (give it to every robot: models.trainer_public_key)")
    return 0


def _add_config(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", "-c", default=DEFAULT_CONFIG_PATH, help=f"trainer TOML ({DEFAULT_CONFIG_PATH})"
    )


def register(subparsers: Any) -> None:
    """Add ``trainer``, ``model``, ``data`` and ``keys`` to the ``cvarl`` parser."""
    trainer = subparsers.add_parser(
        "trainer",
        help="run the offboard trainer daemon (ingest, refit, train, sign, push)",
        description="Ingest every robot's stream, refit and train per robot, register signed "
        "versions and push those that pass the gate, until SIGTERM.",
    )
    _add_config(trainer)
    trainer.set_defaults(handler=_trainer)

    model = subparsers.add_parser(
        "model", help="list, push, roll back and check models", description="Model versions."
    )
    sub = model.add_subparsers(dest="model_command", metavar="COMMAND", required=True)
    listing = sub.add_parser("list", help="registered versions", description="Registered models.")
    listing.add_argument("--robot", help="only this robot's")
    _add_config(listing)
    listing.set_defaults(handler=_model_list)
    push = sub.add_parser(
        "push",
        help="push a version to a robot",
        description="Push VERSION (or 'latest') to --robot R, or with --all push every robot "
        "its own VERSION ('latest': its newest).",
    )
    push.add_argument("version", metavar="VERSION", help="a version number or 'latest'")
    push.add_argument("--robot", help="the robot to push to")
    push.add_argument("--all", action="store_true", help="every robot with a registered model")
    _add_config(push)
    push.set_defaults(handler=_push)
    rollback = sub.add_parser(
        "rollback",
        help="switch a robot back to an installed version",
        description="Activate --to VERSION on the robot, or the version below its active one.",
    )
    rollback.add_argument("--robot", required=True, help="the robot")
    rollback.add_argument("--to", type=VERSION, help="an installed version (default: the previous)")
    _add_config(rollback)
    rollback.set_defaults(handler=_rollback)
    status = sub.add_parser(
        "status",
        help="ask each live robot what it runs",
        description="Ask every robot with a liveliness token (or --robot R) for its active "
        "version and compare it with the deployments table.",
    )
    status.add_argument("--robot", help="only this robot")
    _add_config(status)
    status.set_defaults(handler=_status)

    data = subparsers.add_parser("data", help="export stored data", description="Stored data.")
    dsub = data.add_subparsers(dest="data_command", metavar="COMMAND", required=True)
    export = dsub.add_parser(
        "export",
        help="a robot's samples as npz (for cvarl identify) or MCAP (Foxglove)",
        description="Write a robot's stored samples as .npz or MCAP.",
    )
    export.add_argument("--robot", required=True)
    export.add_argument("--format", choices=EXPORT_FORMATS, default="npz")
    export.add_argument("--object", help="npz: also write this object's features as y")
    export.add_argument("--out", type=Path, help="output file (default ROBOT.FORMAT)")
    _add_config(export)
    export.set_defaults(handler=_export)

    keys = subparsers.add_parser(
        "keys", help="the trainer's signing keys", description="The trainer's Ed25519 key pair."
    )
    ksub = keys.add_subparsers(dest="keys_command", metavar="COMMAND", required=True)
    init = ksub.add_parser(
        "init",
        help="make the Ed25519 key pair",
        description="Write DIR/trainer.key (0600) and DIR/trainer.pub.",
    )
    init.add_argument("dir", help="folder for trainer.key and trainer.pub")
    init.add_argument("--force", action="store_true", help="replace an existing pair")
    init.set_defaults(handler=_keys_init)
