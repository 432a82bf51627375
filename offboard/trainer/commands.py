"""The trainer side's commands: ``cvarl trainer``, ``cvarl model``, ``cvarl data``, ``cvarl keys``.

Every command but ``keys init`` reads the trainer's TOML config (``--config``, default
/etc/cvarl/trainer.toml) for the store, the bundles and the Zenoh session. The ``model``
and ``fleet`` commands open a Zenoh session of their own and talk to the robots' model
queryables; ``model push`` and ``rollback`` record what happened in the store's
``deployments`` table. The ``model`` commands exit 1, with the robot's reason, when a
robot is offline, gives no reply or an unreadable one, a version is unknown or a push or
rollback is refused, and 2 on a usage error.

Examples:
    cvarl keys init /etc/cvarl/keys
    cvarl trainer --config /etc/cvarl/trainer.toml
    cvarl model list --robot r1
    cvarl model push 7 --robot r1
    cvarl model push latest --all
    cvarl model rollback --robot r1 --to 5
    cvarl model status
    cvarl fleet status
    cvarl data export --robot r1 --format npz --object ball --out r1-ball.npz
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from cvarl.offboard.trainer.config import DEFAULT_CONFIG_PATH, TrainerConfig, load_trainer_config
from cvarl.offboard.trainer.daemon import TrainerDaemon
from cvarl.offboard.trainer.export import EXPORT_FORMATS, export_mcap, export_npz
from cvarl.offboard.trainer.fleet_status import (
    REFUSAL_HEADERS,
    STATUS_HEADERS,
    collect_status,
    refusal_rows,
    status_rows,
)
from cvarl.offboard.trainer.keyfiles import init_keys
from cvarl.offboard.trainer.registry import Registry, UnknownVersionError
from cvarl.offboard.trainer.remote import (
    FleetClient,
    NoValidReplyError,
    PushRefusedError,
    RobotOfflineError,
)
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
#: What a robot or the registry refuses: a ``model`` command prints it and exits 1.
REFUSALS = (PushRefusedError, NoValidReplyError, UnknownVersionError)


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


def _with_fleet(
    args: argparse.Namespace, work: Callable[..., int], config: TrainerConfig | None = None
) -> int:
    """Open the store, a read-only registry and a Zenoh session; run ``work`` with them.

    Args:
        args: The command's arguments (``--config``, unless ``config`` is given).
        work: Called with the store, the registry and a :class:`FleetClient`.
        config: The trainer's config, when the command loaded it already.
    """
    config = config or _config(args)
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
    def work(store: Store, registry: Registry, client: FleetClient) -> int:
        try:
            targets = _push_targets(store, args)
        except NothingToPushError as err:
            logger.error("model push: %s", err)
            return 1
        failed, rows = 0, []
        for robot, version in targets:
            try:
                reply = client.push(store, registry, robot, version)
                rows.append((robot, version, "installed", reply.active_version, reply.reason))
            except REFUSALS as err:
                failed += 1
                rows.append((robot, version, _result(err), _active(err), str(err)))
        print(format_table(("robot", "version", "result", "active", "reason"), rows))
        return 1 if failed else 0

    return _with_fleet(args, work)


class NothingToPushError(CvarlError, LookupError):
    """No registered version matches what ``model push`` was asked to push."""


def _push_targets(store: Store, args: argparse.Namespace) -> list[tuple[str, int]]:
    """Return the (robot, version) pairs ``model push`` sends.

    Raises:
        CvarlError: If VERSION is neither a version number nor ``latest`` (usage).
        NothingToPushError: If no registered version matches.
    """
    latest = args.version == "latest"
    version = None if latest else _version(args.version)
    robots = sorted({m.robot for m in store.models()}) if args.all else [args.robot]
    targets = []
    for robot in robots:
        mine = [m.version for m in store.models(robot)]
        if latest and mine:
            targets.append((robot, mine[-1]))
        elif not latest and (not args.all or version in mine):
            targets.append((robot, version))
    if not targets:
        whose = "any robot" if args.all else f"robot {args.robot}"
        raise NothingToPushError(
            f"no registered model of {whose} matches {args.version!r}; the trainer registers "
            "one after each refit ('cvarl model list' shows them, 'cvarl fleet status' how "
            "far each robot is from its next refit)"
        )
    return targets


def _version(text: str) -> int:
    try:
        return VERSION(text)
    except argparse.ArgumentTypeError as err:
        raise CvarlError(f"model push: VERSION: {err}, or 'latest'") from err


def _result(err: CvarlError) -> str:
    """The result column of a push or rollback that failed."""
    if isinstance(err, RobotOfflineError):
        return "offline"
    return err.reason if isinstance(err, NoValidReplyError) else "refused"


def _active(err: CvarlError) -> int | None:
    """The robot's active version, when its refusal carried it."""
    reply = getattr(err, "reply", None)
    return None if reply is None else reply.active_version


def _rollback(args: argparse.Namespace) -> int:
    def work(store: Store, registry: Registry, client: FleetClient) -> int:
        headers = ("robot", "result", "active", "installed", "reason")
        try:
            before: int | None = client.status(args.robot).active_version
        except NoValidReplyError:
            before = None  # the rollback below fails the same way, and is recorded
        try:
            reply = client.rollback(store, args.robot, args.to)
        except REFUSALS as err:
            reply = getattr(err, "reply", None)
            versions = [] if reply is None else list(reply.versions)
            print(format_table(headers, [(args.robot, _result(err), _active(err), versions, err)]))
            return 1
        reason, after = reply.reason, reply.active_version
        if before is not None and after is not None and after > before:
            reason += f" (forward from v{before}: --to named a newer installed version)"
            logger.warning("model rollback: robot %s moved forward from v%d", args.robot, before)
        row = (args.robot, "rolled back", reply.active_version, list(reply.versions), reason)
        print(format_table(headers, [row]))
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
            except NoValidReplyError as err:
                active, versions, state = None, [], _result(err)
                offline += 1
            agree = "" if state != "online" else ("yes" if active == recorded else "NO")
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


# -- cvarl fleet --------------------------------------------------------------------------


def _fleet_status(args: argparse.Namespace) -> int:
    config = _config(args)

    def work(store: Store, registry: Registry, client: FleetClient) -> int:
        status = collect_status(store, client, config.refit, config.tasks, robot=args.robot)
        if args.json:
            print(json.dumps(status.to_json(), indent=2))
        elif not status.robots:
            print(
                "no robot known: none in the trainer's [tasks], none in its store, and no "
                "liveliness token under the fleet's prefix"
            )
        else:
            print(format_table(STATUS_HEADERS, status_rows(status)))
            refusals = refusal_rows(status)
            if refusals:
                print("\npayloads the trainer refused:")
                print(format_table(REFUSAL_HEADERS, refusals))
            else:
                print("\npayloads the trainer refused: none")
        return 0 if status.robots and all(r.online for r in status.robots) else 1

    return _with_fleet(args, work, config)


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
    """Add ``trainer``, ``model``, ``fleet``, ``data`` and ``keys`` to the ``cvarl`` parser."""
    trainer = subparsers.add_parser(
        "trainer",
        help="run the offboard trainer daemon (ingest, refit, train, sign, push)",
        description="Ingest every robot's stream, refit and train per robot, register signed "
        "versions and push those that pass the gate, until SIGTERM.",
    )
    _add_config(trainer)
    trainer.set_defaults(handler=_trainer)

    model = subparsers.add_parser(
        "model",
        help="list, push, roll back and check models",
        description="The registered model versions and what each robot runs. Every model "
        "command exits 0 when it did what was asked, 1 when a robot or the registry refused "
        "it or a robot gave no valid reply (the table says which: offline, no reply, "
        "unreadable reply, refused), and 2 on a usage error.",
    )
    sub = model.add_subparsers(dest="model_command", metavar="COMMAND", required=True)
    listing = sub.add_parser(
        "list",
        help="registered versions",
        description="List the registered versions: robot, task, parent, per-object orders, "
        "the simulator's success and the parent's on the same starts, and which is active.",
    )
    listing.add_argument("--robot", help="only this robot's versions")
    _add_config(listing)
    listing.set_defaults(handler=_model_list)
    push = sub.add_parser(
        "push",
        help="push a version to a robot",
        description="Push VERSION (or 'latest') to --robot R, or with --all push every robot "
        "its own VERSION ('latest': its newest). A robot installs only versions above every "
        "one it has had; to go back to an older one still installed, use 'cvarl model "
        "rollback --to'.",
    )
    push.add_argument("version", metavar="VERSION", help="a version number or 'latest'")
    targets = push.add_mutually_exclusive_group(required=True)
    targets.add_argument("--robot", help="the robot to push to")
    targets.add_argument("--all", action="store_true", help="every robot with a registered model")
    _add_config(push)
    push.set_defaults(handler=_push)
    rollback = sub.add_parser(
        "rollback",
        help="switch a robot back to an installed version",
        description="Activate --to VERSION on the robot, or the version below its active one. "
        "--to may name a newer installed version (after an earlier rollback); the output "
        "then says the robot moved forward.",
    )
    rollback.add_argument("--robot", required=True, help="the robot")
    rollback.add_argument(
        "--to", type=VERSION, help="an installed version (default: the one below the active one)"
    )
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

    fleet = subparsers.add_parser(
        "fleet",
        help="how the fleet is doing",
        description="The fleet as the trainer and the robots see it.",
    )
    fsub = fleet.add_subparsers(dest="fleet_command", metavar="COMMAND", required=True)
    fleet_status = fsub.add_parser(
        "status",
        help="each robot's state, health, data and models; the trainer's refusals",
        description="Per robot: online, or offline with the reason (no liveliness token, no "
        "queryable, no reply, unreadable reply); from its last telemetry the loop rate, "
        "camera, link, mode, spool backlog and ack lag; samples since its last refit "
        "against what starts the next; its active and latest versions; its last refit. "
        "Then the payloads the trainer refused, by category. Exits 1 when a robot is "
        "offline or none is known.",
    )
    fleet_status.add_argument("--robot", help="only this robot")
    fleet_status.add_argument("--json", action="store_true", help="print one JSON object")
    _add_config(fleet_status)
    fleet_status.set_defaults(handler=_fleet_status)

    data = subparsers.add_parser(
        "data",
        help="export stored data",
        description="The samples the trainer stored, per robot.",
    )
    dsub = data.add_subparsers(dest="data_command", metavar="COMMAND", required=True)
    export = dsub.add_parser(
        "export",
        help="a robot's samples as npz (for cvarl identify) or MCAP (Foxglove)",
        description="Write a robot's stored samples as .npz or MCAP.",
    )
    export.add_argument("--robot", required=True, help="the robot whose samples are written")
    export.add_argument(
        "--format", choices=EXPORT_FORMATS, default="npz", help="the file format (default npz)"
    )
    export.add_argument("--object", help="npz: also write this object's features as y")
    export.add_argument("--out", type=Path, help="output file (default ROBOT.FORMAT)")
    _add_config(export)
    export.set_defaults(handler=_export)

    keys = subparsers.add_parser(
        "keys",
        help="the trainer's signing keys",
        description="The trainer's Ed25519 key pair: robots install only bundles signed by it.",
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
