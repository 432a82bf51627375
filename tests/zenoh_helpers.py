"""Real Zenoh sessions on loopback for tests: free ports and configs with scouting off."""

import json
import socket

import zenoh


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zconf(mode, *, listen=(), connect=()):
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def wait_token(session, key, timeout):
    """Wait until the liveliness token ``key`` reaches ``session``; return whether it did.

    A robot declares its token after its model queryable (onboard/stream.py), and the router
    registers declarations in the order they come, so a get sent once the token is seen is
    routed to the queryable. A get sent earlier can reach the router first and end at once
    with no reply (issue 31).
    """
    import threading

    seen = threading.Event()
    subscriber = session.liveliness().declare_subscriber(
        key, lambda sample: seen.set(), history=True
    )
    try:
        return seen.wait(timeout)
    finally:
        subscriber.undeclare()


def write_minimal_trainer_toml(folder, endpoint, tasks=None):
    """Write ``folder/trainer.toml`` (an empty store, a bundle folder, a router); its path.

    ``tasks`` (robot -> task) fills its ``[tasks]`` table when given.
    """
    from cvarl.offboard.trainer.store import Store

    Store(folder / "t.db").open().close()  # a command opens a store only where one is
    text = (
        f'[store]\npath = "{folder / "t.db"}"\n[bundles]\ndir = "{folder / "b"}"\n'
        f'[zenoh]\nconnect = ["{endpoint}"]\n'
    )
    if tasks:
        text += "[tasks]\n" + "".join(f'{robot} = "{task}"\n' for robot, task in tasks.items())
    path = folder / "trainer.toml"
    path.write_text(text, encoding="utf-8")
    return path
