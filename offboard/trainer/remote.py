"""Talking to robots: model push, rollback and status over their model queryables.

Every operation is a Zenoh get on ``<p>/robot/<id>/model`` with a
:class:`~cvarl.shared.messages.ModelQuery` payload; the robot answers with a
:class:`~cvarl.shared.messages.ModelReply` (docs/WIRE.md, "Model queries"). Each push and
rollback is recorded in the store's ``deployments`` table: ``pushed`` when sent, then
``installed``, ``rolled_back`` or ``rejected`` with the robot's reason, so the table and
what the robot reports agree after every command.

A get with no valid reply ends in one of four ways, each its own error
(:class:`NoValidReplyError` and its subclasses; docs/WIRE.md §7). Two end at once with no
reply at all, which Zenoh gives both when the router routes the get to no queryable and
when a queryable drops the query unanswered; the robot's liveliness token tells them
apart. With no token, no robot answered: it is offline (:class:`RobotOfflineError`). With
its token up, the robot is there but did not reply: its queryable dropped the query, or
is not (yet) routed to (:class:`QueryUnansweredError`). With Zenoh's ``Timeout`` error
reply after ``timeout_s``, the robot got the query and may still be acting on it
(:class:`ReplyTimeoutError`); with replies none of which is this robot's ModelReply: error
replies (the robot's "not served" or "failed"), or payloads that do not decode
(:class:`BadReplyError`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import zenoh

from cvarl.offboard.trainer.registry import Registry
from cvarl.offboard.trainer.store import Store
from cvarl.shared.errors import CvarlError, SchemaError
from cvarl.shared.keys import Keys
from cvarl.shared.messages import ModelQuery, ModelReply, decode, encode

__all__ = [
    "BadReplyError",
    "FleetClient",
    "NoValidReplyError",
    "PushRefusedError",
    "QueryUnansweredError",
    "ReplyTimeoutError",
    "RobotOfflineError",
    "version_name",
]

logger = logging.getLogger(__name__)

#: The error reply Zenoh gives a get whose queryable did not answer in time.
_TIMEOUT = "Timeout"
#: Seconds a missing liveliness token is asked for again before it counts as absent.
TOKEN_SETTLE_S = 0.5


class NoValidReplyError(CvarlError, ConnectionError):
    """A model query got no reply that decodes; a subclass says which way it failed.

    Attributes:
        reason: The way it failed in a few words, for a status table.
    """

    reason = "no valid reply"


class RobotOfflineError(NoValidReplyError):
    """No robot answered: no reply at once, and the robot holds no liveliness token."""

    reason = "no queryable"


class QueryUnansweredError(NoValidReplyError):
    """The robot is there (its liveliness token is up) but the get ended with no reply."""

    reason = "unanswered"


class ReplyTimeoutError(NoValidReplyError):
    """The robot got the query and did not answer within the timeout."""

    reason = "no reply"


class BadReplyError(NoValidReplyError):
    """Replies came, but none decodes as this robot's ModelReply (error replies included)."""

    reason = "unreadable reply"


class PushRefusedError(CvarlError, RuntimeError):
    """A robot refused a push or rollback; the message carries its reason.

    Attributes:
        reply: The robot's reply (its active and installed versions), or ``None`` when the
            trainer refused before asking.
    """

    def __init__(self, message: str, reply: ModelReply | None = None) -> None:
        super().__init__(message)
        self.reply = reply


@dataclass
class FleetClient:
    """Model operations on the fleet's robots.

    Attributes:
        session: An open Zenoh session.
        keys: The fleet's key expressions.
        timeout_s: How long to wait for a robot's reply.
    """

    session: zenoh.Session
    keys: Keys
    timeout_s: float = 5.0

    def live_robots(self) -> list[str]:
        """Return the ids of the robots whose liveliness token is up, sorted."""
        found = set()
        for reply in self.session.liveliness().get(self.keys.all_alive(), timeout=self.timeout_s):
            if reply.ok is not None:
                try:
                    found.add(self.keys.robot_of(str(reply.ok.key_expr)))
                except ValueError:
                    continue
        return sorted(found)

    def query(self, robot: str, query: ModelQuery) -> ModelReply:
        """Send one model query and return the robot's reply.

        Raises:
            RobotOfflineError: If no robot answered: no reply and no liveliness token.
            QueryUnansweredError: If the get ended with no reply while the robot's token is
                up (its queryable dropped the query, or is not routed to yet).
            ReplyTimeoutError: If the robot did not answer within ``timeout_s``.
            BadReplyError: If the replies that came were error replies or did not decode.
        """
        key = self.keys.model(robot)
        started_s = time.monotonic()
        replies = list(self.session.get(key, payload=encode(query), timeout=self.timeout_s))
        if not replies:
            took_ms = (time.monotonic() - started_s) * 1e3
            raise self._no_reply(robot, query.op, took_ms)
        errors = []
        for reply in replies:
            if reply.ok is None:
                errors.append(reply.err.payload.to_bytes().decode(errors="replace"))
                continue
            try:
                answer = decode(reply.ok.payload.to_bytes(), ModelReply)
            except SchemaError as err:
                errors.append(str(err))
                continue
            if answer.robot == robot:
                return answer
            errors.append(f"reply from robot {answer.robot!r}")
        # a timed-out get was seen to end with the same Timeout error twice: name it once
        said = "; ".join(dict.fromkeys(errors))
        acted = "" if query.op == "status" else "it may still have acted on it; "
        if set(errors) == {_TIMEOUT}:
            raise ReplyTimeoutError(
                f"robot {robot}: no reply to '{query.op}' within {self.timeout_s:.1f} s "
                f"({said}); {acted}'cvarl model status' asks what it runs"
            )
        raise BadReplyError(
            f"robot {robot}: no readable reply to '{query.op}': {said}; {acted}check that the "
            "robot runs a cvarl of the same wire version (docs/WIRE.md §7) and read its log"
        )

    def has_token(self, robot: str) -> bool:
        """Return whether the robot's liveliness token is up (the router answers at once).

        A token is asked for again for up to ``TOKEN_SETTLE_S`` before it is called
        absent: a liveliness get sent just after a token reached this client was seen to
        come back empty (1 of 3 fresh-clone test runs).
        """
        deadline = time.monotonic() + TOKEN_SETTLE_S
        while True:
            replies = self.session.liveliness().get(self.keys.alive(robot), timeout=self.timeout_s)
            if any(reply.ok is not None for reply in replies):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)

    def _no_reply(self, robot: str, op: str, took_ms: float) -> NoValidReplyError:
        """The error for a get that ended after ``took_ms`` with no reply at all.

        Zenoh ends a get so both when the router routes it to no queryable and when the
        queryable drops the query unanswered; the robot's liveliness token tells which.
        """
        key, alive = self.keys.model(robot), self.keys.alive(robot)
        ended = f"robot {robot}: no reply to '{op}': the get on {key} ended after {took_ms:.0f} ms"
        if not self.has_token(robot):
            return RobotOfflineError(
                f"{ended} with no reply and {alive} holds no liveliness token: no robot "
                "answered, so the query reached no robot (the router knows no queryable on "
                f"{key}); start the robot's agent or check its connection to the router "
                "('cvarl fleet status' lists the robots online)"
            )
        acted = "" if op == "status" else "; 'cvarl model status' asks what it runs now"
        return QueryUnansweredError(
            f"{ended} with no reply, though its liveliness token on {alive} is up: the robot "
            "is there but did not reply (its model queryable dropped the query unanswered, "
            "or the router has not routed it yet); retry in a few seconds, and if it repeats "
            "read the robot's log: a cvarl robot answers or refuses every query it gets "
            f"(docs/WIRE.md §7){acted}"
        )

    def status(self, robot: str) -> ModelReply:
        """Ask a robot what it runs."""
        return self.query(robot, ModelQuery(op="status"))

    def push(self, store: Store, registry: Registry, robot: str, version: int) -> ModelReply:
        """Push a registered version to a robot and record the outcome.

        Raises:
            UnknownVersionError: If the version is not registered.
            PushRefusedError: If the version is another robot's, or the robot rejected it.
            NoValidReplyError: If the robot did not answer (recorded as rejected).
        """
        row = registry.model(version)
        if row.robot != robot:
            raise PushRefusedError(
                f"model v{version} was fitted for robot {row.robot}, not {robot}; models are "
                f"per robot (see 'cvarl model list --robot {robot}')"
            )
        data = registry.bundle_bytes(version)
        store.add_deployment(robot, version, "pushed", f"{len(data)} bytes")
        reply = self._granted(store, robot, version, ModelQuery(op="push", bundle=data))
        store.add_deployment(robot, reply.active_version, "installed", reply.reason)
        logger.info("robot %s: installed %s", robot, version_name(reply.active_version))
        return reply

    def rollback(self, store: Store, robot: str, to: int | None = None) -> ModelReply:
        """Ask a robot to switch back to ``to`` (or its previous version) and record it.

        Raises:
            PushRefusedError: If the robot refused (no such version installed, or none older).
            NoValidReplyError: If the robot did not answer (recorded as rejected).
        """
        reply = self._granted(store, robot, to, ModelQuery(op="rollback", version=to))
        store.add_deployment(robot, reply.active_version, "rolled_back", reply.reason)
        logger.info("robot %s: switched to %s", robot, version_name(reply.active_version))
        return reply

    def _granted(
        self, store: Store, robot: str, version: int | None, query: ModelQuery
    ) -> ModelReply:
        """Send a push or rollback; record a refusal or no reply as ``rejected`` and raise."""
        try:
            reply = self.query(robot, query)
        except NoValidReplyError as err:
            store.add_deployment(robot, version, "rejected", str(err))
            raise
        if not reply.ok:
            store.add_deployment(robot, version, "rejected", reply.reason)
            if query.op == "rollback":
                what = "the rollback" + ("" if version is None else f" to v{version}")
                hint = ""
            else:
                what, hint = f"v{version}", _push_hint(robot, version, reply)
            raise PushRefusedError(f"robot {robot} refused {what}: {reply.reason}{hint}", reply)
        return reply


def version_name(version: int | None) -> str:
    """Return ``v3`` for version 3 and ``none`` for no version, for messages and logs."""
    return "none" if version is None else f"v{version}"


def _push_hint(robot: str, version: int | None, reply: ModelReply) -> str:
    """What to do instead of a refused push of ``version``, from the robot's reply.

    A robot installs only versions above every one it has had (docs/WIRE.md §7): an older
    one still installed is reached by a rollback, and one pruned away is gone.
    """
    installed = list(reply.versions)
    if version is None or not installed or version > installed[-1]:
        return ""
    if version == reply.active_version:
        return f"; v{version} is already active on {robot}"
    if version in installed:
        return (
            f"; v{version} is still installed on {robot} (active "
            f"{version_name(reply.active_version)}): 'cvarl model rollback --robot {robot} "
            f"--to {version}' activates it"
        )
    return (
        f"; v{version} is below {robot}'s highest v{installed[-1]} and no longer installed "
        f"(installed: {installed}): roll back to one of those with 'cvarl model rollback "
        f"--robot {robot} --to N', or push a newer version"
    )
