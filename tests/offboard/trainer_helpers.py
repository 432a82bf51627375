"""Records, stores and trainer configs for the trainer's tests."""

from __future__ import annotations

import math
import time

import numpy as np

from cvarl.offboard.trainer.learning import RefitJob, TrainSettings
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.messages import ObjectFeatures, ObsAction


def obs(
    seq,
    *,
    robot="r1",
    boot="b1",
    t_s=None,
    event=None,
    reward=None,
    ball=(320.0, 240.0),
    resend=False,
    mode="explore",
    action=3,
):
    """An ObsAction with a visible ball (or ``ball=None``: not visible)."""
    return ObsAction(
        robot=robot,
        boot=boot,
        seq=seq,
        t_s=seq / 30 if t_s is None else t_s,
        action=action,
        u=tuple(float(v) for v in ACTION_TABLE[action]),
        mode=mode,
        objects={"ball": ObjectFeatures(kind="ball", y=None if ball is None else tuple(ball))},
        reward=reward,
        event=event,
        resend=resend,
    )


def wait(predicate, timeout_s, interval_s=0.05):
    """Poll ``predicate`` until it is true (True) or ``timeout_s`` passes (False)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return False


def circle(seq):
    """A ball position that moves with seq (distinct features per row)."""
    return (320.0 + 100 * math.cos(seq / 10), 240.0 + 50 * math.sin(seq / 10))


def held_action(seq):
    """An action index held for 7 steps at a time, cycling through the table."""
    return (seq // 7 * 5) % len(ACTION_TABLE)


def write_trainer_toml(folder, endpoint, *, tasks=None, extra=""):
    """Write a trainer config for tests (keys made here); return its path."""
    from cvarl.offboard.trainer.keyfiles import init_keys

    keys_dir = folder / "keys"
    if not (keys_dir / "trainer.key").exists():
        init_keys(keys_dir)
    lines = [
        "[store]",
        f'path = "{folder / "trainer.db"}"',
        "[keys]",
        f'private_key = "{keys_dir / "trainer.key"}"',
        "[bundles]",
        f'dir = "{folder / "bundles"}"',
        "[zenoh]",
        f'connect = ["{endpoint}"]',
        "[ingest]",
        "ack_repeat_s = 0.2",
        "[tasks]",
        *(f'{robot} = "{task}"' for robot, task in (tasks or {}).items()),
        extra,
    ]
    path = folder / "trainer.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def collected_job(
    data, settings: TrainSettings, *, robot: str = "r1", task: str = "shoot", version: int = 1
) -> RefitJob:
    """A refit job of rows from ``sim.collect`` (no rewards or terminal events logged)."""
    n = len(data.u)
    return RefitJob(
        robot=robot,
        task=task,
        version=version,
        u=data.u,
        y=data.y,
        episode=data.episode,
        reward=np.zeros(n),
        terminal=np.zeros(n, bool),
        actions=data.actions,
        settings=settings,
    )
