"""``cvarl data export``: a robot's stored stream as ``.npz`` (for ``cvarl identify``) or MCAP.

npz: the layout of ``cvarl sim collect`` (``u``, ``actions``, ``episode``, ``y_<name>`` per
object, plus ``reward``, ``terminal``, ``t_s``); with ``--object NAME`` also ``y``, that
object's features, so the file opens directly in ``cvarl identify``. ``--object`` must be in
the robot's stream and, for a robot the trainer learns for, one its models use
(:func:`check_modelled`). It holds each boot's
contiguous samples only, those the store has cut into episodes (up to the trainer's ack):
a sample past an unfilled seq gap is stored but not yet in an episode, since a window must
not span the gap. The npz counts those in ``left_out`` and says why in ``note`` (empty
when none were); they come in once the gap is filled by a resend or reported lost
(docs/WIRE.md §5). The MCAP export holds every stored sample.

MCAP (https://mcap.dev, opens in Foxglove), JSON messages (Foxglove cannot decode
msgpack); log time is the trainer's receive time, publish time the same (the robot's
``t_s`` is a monotonic clock of its own and is kept in the messages):

- ``/cvarl/<robot>/obs``: every stored sample, schema ``cvarl.ObsAction`` (the JSON
  schema below: the sample's fields, features as arrays or null);
- ``/cvarl/<robot>/camera``: the camera snapshots the trainer kept
  (:mod:`~cvarl.offboard.trainer.snapshots`: the newest ``snapshots.keep_per_robot``,
  with the gaps of a best-effort stream), Foxglove's well-known schema
  ``foxglove.CompressedImage`` (``timestamp`` the receive time, ``frame_id``
  ``<robot>/camera``, ``format`` ``jpeg``, ``data`` base64), which Foxglove's Image panel
  shows as they are.

Example:
    cvarl data export --robot r1 --format npz --object ball --out r1-ball.npz
"""

from __future__ import annotations

import base64
import json
import logging
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from mcap.writer import Writer

from cvarl.offboard.learning.tasks import TASK_OBJECTS
from cvarl.offboard.trainer.dataset import robot_arrays
from cvarl.offboard.trainer.snapshots import SnapshotRow
from cvarl.offboard.trainer.store import Store, decode_objects
from cvarl.shared.errors import ConfigError

__all__ = ["EXPORT_FORMATS", "check_modelled", "export_mcap", "export_npz"]

logger = logging.getLogger(__name__)

EXPORT_FORMATS = ("npz", "mcap")
_LEFT_OUT_NOTE = (
    "{n} stored samples left out: they follow an unfilled seq gap, so they are not cut into "
    "episodes yet (a window must not span the gap); they come in once the gap is filled by a "
    "resend or reported lost (docs/WIRE.md §5). The MCAP export holds every stored sample."
)

_SCHEMA = {
    "type": "object",
    "title": "cvarl.ObsAction",
    "properties": {
        "boot": {"type": "string"},
        "seq": {"type": "integer"},
        "t_s": {"type": "number", "description": "robot monotonic clock, s"},
        "action": {"type": "integer"},
        "u": {"type": "array", "items": {"type": "number"}, "description": "v, phi"},
        "mode": {"type": "string"},
        "model_version": {"type": "integer"},
        "state": {"type": ["integer", "null"]},
        "objects": {"type": "object", "description": "name -> {kind, y (px) or null}"},
        "reward": {"type": ["number", "null"]},
        "event": {"type": ["string", "null"]},
        "restart": {
            "type": "boolean",
            "description": "the robot's history restarted since the previous record",
        },
    },
}


#: Foxglove's well-known schema of a compressed image, in its JSON form.
_COMPRESSED_IMAGE = {
    "title": "foxglove.CompressedImage",
    "description": "A compressed image",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "description": "Timestamp of image",
        },
        "frame_id": {"type": "string", "description": "Frame of reference for the image"},
        "data": {
            "type": "string",
            "contentEncoding": "base64",
            "description": "Compressed image data",
        },
        "format": {"type": "string", "description": "Image format: jpeg"},
    },
}


def check_modelled(robot: str, task: str | None, object_name: str | None) -> None:
    """Refuse ``--object`` naming an object the robot's models are not built from.

    A robot streams every object it extracts (a passer sees the goal too), but its task's
    models use only some (:data:`~cvarl.offboard.learning.tasks.TASK_OBJECTS`); the others
    are mostly out of its view (72% of the rows of the goal a demo's passer streamed were NaN).

    Args:
        robot: The robot.
        task: Its task in the trainer's ``[tasks]``, or ``None`` for a robot stored only
            (then every streamed object is accepted).
        object_name: The object asked for, or ``None``.

    Raises:
        ConfigError: Naming the objects its models use, and where the others are.
    """
    if task is None or object_name is None or object_name in TASK_OBJECTS[task]:
        return
    raise ConfigError(
        f"data export --object {object_name}: robot {robot}'s models (task {task}) are built "
        f"from {list(TASK_OBJECTS[task])}; pick one of them (an npz export without --object "
        "still holds every streamed object as y_<name>, for 'cvarl identify --object')"
    )


def export_npz(store: Store, robot: str, path: Path, *, object_name: str | None) -> int:
    """Write a robot's contiguous samples as ``.npz``; return the rows written.

    Samples past an unfilled seq gap are left out, counted and explained in the file
    (``left_out``, ``note``; see the module docstring) and in a logged warning.

    Raises:
        ConfigError: If the robot has no samples, or ``object_name`` is not in its stream.
    """
    arrays = robot_arrays(store, robot, modes=("explore", "greedy", "stop", "failsafe"))
    if not len(arrays):
        raise ConfigError(f"data export: robot {robot} has no stored samples")
    out = {
        "u": arrays.u,
        "actions": arrays.action,
        "episode": arrays.episode,
        "reward": arrays.reward,
        "terminal": arrays.terminal,
        "t_s": arrays.t_s,
        **{f"y_{name}": y for name, y in arrays.y.items()},
    }
    if object_name is not None:
        if object_name not in arrays.y:
            raise ConfigError(
                f"data export --object {object_name}: robot {robot} streams "
                f"{sorted(arrays.y)}; pick one of them"
            )
        out["y"] = arrays.y[object_name]
    left_out = store.sample_count(robot) - len(arrays)
    out["left_out"] = np.int64(left_out)
    out["note"] = np.str_(_LEFT_OUT_NOTE.format(n=left_out) if left_out else "")
    if left_out:
        logger.warning("data export: robot %s: %s", robot, out["note"])
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **out)
    return len(arrays)


def export_mcap(
    store: Store,
    robot: str,
    path: Path,
    *,
    object_name: str | None,
    snapshots: Iterable[SnapshotRow] = (),
) -> tuple[int, int]:
    """Write a robot's samples and camera snapshots as MCAP with JSON messages.

    Args:
        store: The trainer's store.
        robot: The robot.
        path: The MCAP file to write.
        object_name: Only this object's features in the samples; ``None``: all.
        snapshots: The robot's stored snapshots, oldest first.

    Returns:
        The samples and the images written.

    Raises:
        ConfigError: If the robot has no samples, or ``object_name`` is not in its stream.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    count = 0
    streamed: set[str] = set()
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="cvarl")
        schema = writer.register_schema(
            name="cvarl.ObsAction", encoding="jsonschema", data=json.dumps(_SCHEMA).encode()
        )
        channel = writer.register_channel(
            topic=f"/cvarl/{robot}/obs", message_encoding="json", schema_id=schema
        )
        for row in store.iter_samples(robot):
            decoded = decode_objects(row["objects"])
            streamed.update(decoded)
            objects = {
                name: {"kind": kind, "y": None if y is None else list(y)}
                for name, (kind, y) in decoded.items()
                if object_name is None or name == object_name
            }
            message = {
                "boot": row["boot"],
                "seq": row["seq"],
                "t_s": row["t_s"],
                "action": row["action"],
                "u": [row["v"], row["phi"]],
                "mode": row["mode"],
                "model_version": row["model_version"],
                "state": row["state"],
                "objects": objects,
                "reward": row["reward"],
                "event": row["event"],
                "restart": bool(row["restart"]),
            }
            stamp_ns = int(row["received_s"] * 1e9)
            writer.add_message(
                channel_id=channel,
                log_time=stamp_ns,
                publish_time=stamp_ns,
                sequence=row["seq"] & 0xFFFFFFFF,
                data=json.dumps(message).encode(),
            )
            count += 1
        images = _write_images(writer, robot, snapshots)
        writer.finish()
    if not count:
        path.unlink()
        raise ConfigError(f"data export: robot {robot} has no stored samples")
    if object_name is not None and object_name not in streamed:
        path.unlink()
        raise ConfigError(
            f"data export --object {object_name}: robot {robot} streams {sorted(streamed)}; "
            "pick one of them"
        )
    return count, images


def _write_images(writer: Writer, robot: str, snapshots: Iterable[SnapshotRow]) -> int:
    """Write the snapshots on ``/cvarl/<robot>/camera`` as foxglove.CompressedImage."""
    schema = writer.register_schema(
        name="foxglove.CompressedImage",
        encoding="jsonschema",
        data=json.dumps(_COMPRESSED_IMAGE).encode(),
    )
    channel = writer.register_channel(
        topic=f"/cvarl/{robot}/camera", message_encoding="json", schema_id=schema
    )
    count = 0
    for row in snapshots:
        stamp_ns = int(row.received_s * 1e9)
        message = {
            "timestamp": {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000},
            "frame_id": f"{robot}/camera",
            "format": "jpeg",
            "data": base64.b64encode(row.jpeg).decode("ascii"),
        }
        writer.add_message(
            channel_id=channel,
            log_time=stamp_ns,
            publish_time=stamp_ns,
            sequence=count,
            data=json.dumps(message).encode(),
        )
        count += 1
    return count
