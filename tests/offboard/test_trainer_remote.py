"""FleetClient's no-reply errors, each its own error class.

A query that reached no robot, one left unanswered, one answered with an error or with a
payload that does not decode.
"""

import threading
import time

import pytest
import zenoh
from zenoh_helpers import wait_token, zconf

from cvarl.offboard.trainer.remote import (
    BadReplyError,
    FleetClient,
    ReplyTimeoutError,
    RobotOfflineError,
)
from cvarl.shared.keys import Keys
from cvarl.shared.messages import ModelQuery, ModelReply, encode

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(60)]
KEYS = Keys()
PUSH = ModelQuery(op="push", bundle=b"\x00" * 16)


def test_a_query_no_robot_serves_ends_at_once_and_says_it_reached_none(router, client):
    fleet = FleetClient(client, KEYS, timeout_s=5.0)
    started_s = time.monotonic()
    with pytest.raises(RobotOfflineError, match="reached no robot") as caught:
        fleet.query("r1", PUSH)
    assert time.monotonic() - started_s < 2.5  # the router's final reply, not the timeout
    assert "no reply to 'push': the router knows no queryable on cvarl/robot/r1/model" in str(
        caught.value
    )


def test_a_query_the_robot_leaves_unanswered_times_out_and_may_have_acted(router, client):
    held, took = [], threading.Event()

    def hold(query):  # a robot that got the push and is still installing it
        held.append(query)
        took.set()

    with zenoh.open(zconf("client", connect=[router[0]])) as robot:
        queryable = robot.declare_queryable(KEYS.model("r1"), hold)
        token = robot.liveliness().declare_token(KEYS.alive("r1"))
        assert wait_token(client, KEYS.alive("r1"), 10.0)
        fleet = FleetClient(client, KEYS, timeout_s=0.5)
        with pytest.raises(ReplyTimeoutError) as caught:
            fleet.query("r1", PUSH)
        assert took.is_set()
        message = str(caught.value)
        assert "no reply to 'push' within 0.5 s (Timeout); it may still have acted" in message
        with pytest.raises(ReplyTimeoutError) as status:
            fleet.status("r1")
        assert "(Timeout); 'cvarl model status' asks" in str(status.value)  # status acts on nothing
        for query in held:
            query.drop()
        token.undeclare()
        queryable.undeclare()


def test_an_answering_robot_is_answered_once(router, client):
    reply = ModelReply(robot="r1", op="status", ok=True, reason="active", active_version=2)

    def answer(query):
        query.reply(KEYS.model("r1"), encode(reply))

    with zenoh.open(zconf("client", connect=[router[0]])) as robot:
        queryable = robot.declare_queryable(KEYS.model("r1"), answer)
        token = robot.liveliness().declare_token(KEYS.alive("r1"))
        assert wait_token(client, KEYS.alive("r1"), 10.0)
        assert FleetClient(client, KEYS, timeout_s=5.0).status("r1") == reply
        token.undeclare()
        queryable.undeclare()


@pytest.mark.parametrize(
    ("answer", "said"),
    [
        (lambda q: q.reply_err(b"r1: model query failed: boom"), "r1: model query failed: boom"),
        (lambda q: q.reply(KEYS.model("r1"), b"\xc1"), "not msgpack"),
    ],
    ids=["error reply", "undecodable"],
)
def test_a_reply_that_is_not_a_model_reply_is_unreadable_at_once_not_a_timeout(
    router, client, answer, said
):
    with zenoh.open(zconf("client", connect=[router[0]])) as robot:
        queryable = robot.declare_queryable(KEYS.model("r1"), answer)
        token = robot.liveliness().declare_token(KEYS.alive("r1"))
        assert wait_token(client, KEYS.alive("r1"), 10.0)
        fleet = FleetClient(client, KEYS, timeout_s=5.0)
        started_s = time.monotonic()
        with pytest.raises(BadReplyError) as caught:
            fleet.status("r1")
        assert time.monotonic() - started_s < 2.5  # the reply itself ended the get
        message = str(caught.value)
        assert "no readable reply to 'status'" in message and said in message, message
        assert "within" not in message and caught.value.reason == "unreadable reply"
        token.undeclare()
        queryable.undeclare()
