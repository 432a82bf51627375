"""The trainer side's commands: ``cvarl trainer``, ``cvarl model``, ``cvarl data``, ``cvarl keys``.

Every command but ``keys init`` reads the trainer's TOML config (``--config``, default
/etc/cvarl/trainer.toml) for the store, the bundles and the Zenoh session. The ``model``
and ``fleet`` commands open a Zenoh session of their own and talk to the robots' model
queryables; ``model push`` and ``rollback`` record what happened in the store's
``deployments`` table, ``model pin``, ``unpin`` and ``rollback`` (which pins by default)
the robot's pin in its ``pins`` table (:mod:`cvarl.offboard.trainer.pins`). The ``model``
commands exit 1, with the robot's reason, when a robot is offline, gives no reply or an
unreadable one, a version is unknown or a push or rollback is refused (a pinned robot's
push too), and 2 on a usage error. A version is a number or its name in the tables
(``v3``). ``fleet status`` exits 1 when a robot is offline, stale or failing.

Examples:
    cvarl keys init /etc/cvarl/keys
    cvarl trainer --config /etc/cvarl/trainer.toml
    cvarl model list --robot r1
    cvarl model push 7 --robot r1
    cvarl model push latest --all
    cvarl model rollback --robot r1 --to v5
    cvarl model pin --robot r1 v5
    cvarl model unpin --robot r1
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
from cvarl.offboard.trainer.export import (
    EXPORT_FORMATS,
    check_modelled,
    export_mcap,
    export_npz,
)
from cvarl.offboard.trainer.fleet_status import (
    REFUSAL_HEADERS,
    STATUS_HEADERS,
    collect_status,
    refusal_rows,
    status_rows,
)
from cvarl.offboard.trainer.keyfiles import init_keys
from cvarl.offboard.trainer.pins import Pin, current_pin, pin, release_hint, unpin
from cvarl.offboard.trainer.registry import Registry, UnknownVersionError
from cvarl.offboard.trainer.remote import (
    FleetClient,
    NoValidReplyError,
    PushRefusedError,
    RobotOfflineError,
    version_name,
)
from cvarl.offboard.trainer.snapshots import SnapshotStore
from cvarl.offboard.trainer.store import Store, StoreError
from cvarl.offboard.trainer.verdicts import HealthRules
from cvarl.shared.cli_args import VersionNumber, float_above
from cvarl.shared.errors import CvarlError
from cvarl.shared.keys import Keys
from cvarl.shared.zenoh_config import open_now

__all__ = ["format_table", "parse_version", "push_version", "register"]

logger = logging.getLogger(__name__)
#: A model version, ``3`` or ``v3``: the store's versions count from 1 and are SQLite
#: integers.
parse_version = VersionNumber(1, 2**63 - 1)


def push_version(text: str) -> int | str:
    """An argparse type for ``model push``'s VERSION: ``latest``, or a version (``3``, ``v3``).

    Raises:
        argparse.ArgumentTypeError: If ``text`` is neither.
    """
    if text == "latest":
        return text
    try:
        return parse_version(text)
    except argparse.ArgumentTypeError as err:
        raise argparse.ArgumentTypeError(f"{err}, or 'latest'") from None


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
    """Open the trainer's store for an operator's command, which never creates one.

    Raises:
        StoreError: If no file is at ``[store] path``: a config that is not the trainer's
            would otherwise show an empty store just made ("no models registered").
    """
    path = Path(config.store.path)
    if not path.is_file():
        raise StoreError(
            f"trainer store {path}: no such file; the trainer makes it at its first start "
            "('cvarl trainer --config CONFIG'): pass the config of the trainer that runs "
            "(--config), or start that trainer first"
        )
    return Store(path, rules=config.episodes.rules()).open()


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
            held = current_pin(store, robot)
            if held is not None:
                failed += 1
                rows.append((robot, version, "pinned", None, _pinned_refusal(held, version)))
                continue
            try:
                reply = client.push(store, registry, robot, version)
                rows.append((robot, version, "installed", reply.active_version, reply.reason))
            except REFUSALS as err:
                failed += 1
                rows.append((robot, version, _result(err), _active(err), str(err)))
        print(format_table(("robot", "version", "result", "active", "reason"), rows))
        return 1 if failed else 0

    return _with_fleet(args, work)


def _pinned_refusal(held: Pin, version: int) -> str:
    """Why a push to a pinned robot is refused, and the two ways on."""
    return (
        f"pinned at {version_name(held.version)} since {_stamp(held.time_s)}: "
        f"'cvarl model pin --robot {held.robot} v{version}' moves the pin there, "
        f"{release_hint(held.robot)}"
    )


class NothingToPushError(CvarlError, LookupError):
    """No registered version matches what ``model push`` was asked to push."""


def _push_targets(store: Store, args: argparse.Namespace) -> list[tuple[str, int]]:
    """Return the (robot, version) pairs ``model push`` sends.

    Raises:
        NothingToPushError: If no registered version matches.
    """
    latest = args.version == "latest"
    version = None if latest else args.version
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
        after = reply.active_version
        result, reason = _switched(before, after, reply.reason)
        if result == "moved forward":
            logger.warning("model rollback: robot %s %s", args.robot, reason)
        print(format_table(headers, [(args.robot, result, after, list(reply.versions), reason)]))
        print(_pin_after_rollback(store, args, after))
        return 0

    return _with_fleet(args, work)


def _switched(before: int | None, after: int | None, said: str) -> tuple[str, str]:
    """Return what a rollback did (the result column) and its reason, from the versions."""
    if before is None or after is None or after == before:
        return ("rolled back" if before is None else "unchanged"), said
    if after < before:
        return "rolled back", said
    return "moved forward", (
        f"moved forward from v{before} to v{after}: --to named a newer installed version"
    )


def _pin_after_rollback(store: Store, args: argparse.Namespace, active: int | None) -> str:
    """Pin the robot at ``active`` (unless --no-pin and it had no pin); say what holds it."""
    robot = args.robot
    held = current_pin(store, robot)
    if not args.pin and held is None:
        return (
            f"\n{robot} is not pinned (--no-pin): the trainer may push it the next version "
            "that passes its gate"
        )
    pin(store, robot, active, f"model rollback to {version_name(active)}")
    moved = "" if held is None else f" (the pin moved from {version_name(held.version)})"
    return (
        f"\n{robot} pinned at {version_name(active)}{moved}: the trainer pushes it no new "
        f"version; {release_hint(robot)}"
    )


def _pin(args: argparse.Namespace) -> int:
    def work(store: Store, registry: Registry, client: FleetClient) -> int:
        headers = ("robot", "result", "active", "installed", "reason")
        try:
            reply = client.status(args.robot)
            if args.version is not None and args.version != reply.active_version:
                if args.version in reply.versions:
                    reply = client.rollback(store, args.robot, args.version)
                else:
                    reply = client.push(store, registry, args.robot, args.version)
        except REFUSALS as err:
            print(format_table(headers, [(args.robot, _result(err), _active(err), [], err)]))
            return 1
        held = pin(store, args.robot, reply.active_version, f"model pin: {reply.reason}")
        print(
            f"{args.robot} pinned at {version_name(held.version)}: the trainer pushes it no new "
            f"version; {release_hint(args.robot)}"
        )
        return 0

    return _with_fleet(args, work)


def _unpin(args: argparse.Namespace) -> int:
    store = _store(_config(args))
    try:
        released = unpin(store, args.robot, "model unpin")
    finally:
        store.close()
    if released is None:
        print(f"{args.robot} is not pinned; nothing to release")
    else:
        print(
            f"{args.robot} released from {version_name(released.version)} (pinned since "
            f"{_stamp(released.time_s)}): the trainer pushes it the next version that passes "
            "its gate"
        )
    return 0


def _status(args: argparse.Namespace) -> int:
    def work(store: Store, registry: Registry, client: FleetClient) -> int:
        robots = [args.robot] if args.robot else client.live_robots()
        if not robots:
            print("no robot is online (no liveliness token under the fleet's prefix)")
            return 1
        rows, failures = [], []
        counters = {r["robot"]: r for r in store.robots()}
        for robot in robots:
            known = counters.get(robot, {})
            recorded = store.active_version(robot)
            try:
                reply = client.status(robot)
                active, versions, state = reply.active_version, list(reply.versions), "online"
            except NoValidReplyError as err:
                active, versions, state = None, [], _result(err)
                failures.append(str(err))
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
        for failure in failures:  # each says which way the query failed and what to do
            print(failure)
        return 1 if failures else 0

    return _with_fleet(args, work)


# -- cvarl fleet --------------------------------------------------------------------------


def _fleet_status(args: argparse.Namespace) -> int:
    config = _config(args)

    rules = HealthRules(stale_after_s=args.stale_after_s, loop_target_hz=args.loop_target_hz)

    def work(store: Store, registry: Registry, client: FleetClient) -> int:
        status = collect_status(
            store, client, config.refit, config.tasks, robot=args.robot, rules=rules
        )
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
        return 0 if status.robots and all(r.healthy for r in status.robots) else 1

    return _with_fleet(args, work, config)


# -- cvarl data, cvarl keys ---------------------------------------------------------------


def _export(args: argparse.Namespace) -> int:
    config = _config(args)
    check_modelled(args.robot, config.tasks.get(args.robot), args.object)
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
        "it or a robot gave no valid reply (the table says which: offline, unanswered, no "
        "reply, unreadable reply, refused), and 2 on a usage error.",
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
    push.add_argument(
        "version",
        metavar="VERSION",
        type=push_version,
        help="a version, 5 or v5, or 'latest' (each robot's newest)",
    )
    targets = push.add_mutually_exclusive_group(required=True)
    targets.add_argument("--robot", help="the robot to push to")
    targets.add_argument("--all", action="store_true", help="every robot with a registered model")
    _add_config(push)
    push.set_defaults(handler=_push)
    rollback = sub.add_parser(
        "rollback",
        help="switch a robot back to an installed version",
        description="Activate --to VERSION on the robot, or the version below its active one, "
        "and pin the robot there (the trainer pushes it no new version until 'cvarl model "
        "unpin'; --no-pin leaves an unpinned robot unpinned, and a pinned one's pin moves "
        "with it). --to may name a newer installed version (after an earlier rollback); the "
        "result then says 'moved forward'.",
    )
    rollback.add_argument("--robot", required=True, help="the robot")
    rollback.add_argument(
        "--to",
        type=parse_version,
        help="an installed version, 5 or v5 (default: the one below the active one)",
    )
    rollback.add_argument(
        "--no-pin",
        dest="pin",
        action="store_false",
        help="do not pin the robot at the version rolled back to",
    )
    _add_config(rollback)
    rollback.set_defaults(handler=_rollback)
    pinning = sub.add_parser(
        "pin",
        help="hold a robot at a version: the trainer pushes it nothing",
        description="Pin --robot R at VERSION (default: the version it runs), activating "
        "VERSION first (a rollback if installed, else a push). The trainer keeps every "
        "version that passes its gate unpushed while R is pinned, and 'cvarl model push' "
        "refuses it; the pin is kept in the trainer's store, across restarts, until 'cvarl "
        "model unpin'.",
    )
    pinning.add_argument("--robot", required=True, help="the robot")
    pinning.add_argument(
        "version",
        metavar="VERSION",
        nargs="?",
        type=parse_version,
        help="a registered version of the robot, 5 or v5 (default: the one it runs)",
    )
    _add_config(pinning)
    pinning.set_defaults(handler=_pin)
    unpinning = sub.add_parser(
        "unpin",
        help="release a robot's pin",
        description="Release --robot R's pin: the trainer pushes it the next version that "
        "passes its gate.",
    )
    unpinning.add_argument("--robot", required=True, help="the robot")
    _add_config(unpinning)
    unpinning.set_defaults(handler=_unpin)
    status = sub.add_parser(
        "status",
        help="ask each live robot what it runs",
        description="Ask every robot with a liveliness token (or --robot R) for its active "
        "version and compare it with the deployments table; each robot that gave no valid "
        "reply is then named with the way its query failed and what to do.",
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
        description="Per robot: online (it answers and its telemetry is fresh), stale (it "
        "answers, but its last telemetry is older than --stale-after-s or never came), or "
        "offline with the reason (no liveliness token, no queryable, unanswered, no reply, "
        "unreadable reply); from its last telemetry the loop rate, camera, link, mode, spool "
        "backlog and ack lag (its steps the trainer has not acked, timed on the robot's clock); "
        "samples since its last refit against what starts the next; its active version, "
        "pin and latest version; its last refit; warnings (failsafe, camera stalled, link "
        "fault, a loop below 80% of --loop-target-hz). Then the payloads the trainer "
        "refused, by category. Exits 0 when every robot is online with no warning, 1 when "
        "a robot is offline, stale or failing, or none is known.",
    )
    fleet_status.add_argument("--robot", help="only this robot")
    fleet_status.add_argument(
        "--stale-after-s",
        type=float_above(0),
        default=HealthRules.stale_after_s,
        metavar="S",
        help=f"telemetry older than this is stale (default {HealthRules.stale_after_s:g})",
    )
    fleet_status.add_argument(
        "--loop-target-hz",
        type=float_above(0),
        default=HealthRules.loop_target_hz,
        metavar="HZ",
        help=f"the robots' control rate, their camera.fps (default {HealthRules.loop_target_hz:g})",
    )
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
    export.add_argument(
        "--object",
        help="npz: also write this object's features as y; mcap: only this object's "
        "(one of those the robot's models use, when [tasks] names the robot)",
    )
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
