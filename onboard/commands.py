"""``cvarl onboard``: run the robot's agent, or calibrate its colours.

Examples:
    cvarl onboard --config /etc/cvarl/robot.toml
    cvarl onboard calibrate field.png -c /etc/cvarl/robot.toml --sample ball:320,240 --out masks
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import signal
import threading
from typing import Any

import cv2
import numpy as np

from cvarl.firmware_bridge.link import MotorLink
from cvarl.onboard.agent import Agent
from cvarl.onboard.blobs import BlobsConfig
from cvarl.onboard.calibrate import parse_sample
from cvarl.onboard.calibrate_check import calibrate
from cvarl.onboard.camera import open_camera
from cvarl.onboard.config import OnboardConfig
from cvarl.onboard.identity import check_certificate
from cvarl.onboard.models import ModelManager, ModelStore
from cvarl.onboard.spool import Spool
from cvarl.onboard.stream import Stream
from cvarl.shared.bundle import load_public_key
from cvarl.shared.config import load_toml, to_mapping
from cvarl.shared.errors import ConfigError, UsageError
from cvarl.shared.zenoh_config import open_config

__all__ = ["load_config", "main_calibrate", "main_run", "register"]

logger = logging.getLogger(__name__)


def register(subparsers: Any) -> None:
    """Add ``onboard`` (run) and ``onboard calibrate`` to the ``cvarl`` parser."""
    parser = subparsers.add_parser(
        "onboard",
        help="run the robot's agent (camera -> policy -> motors, streamed over Zenoh)",
        description="Run the onboard agent with a robot config, or calibrate colours.",
    )
    parser.add_argument("--config", "-c", help="the robot's TOML config (deploy/robots/*.toml)")
    parser.set_defaults(handler=main_run)
    sub = parser.add_subparsers(dest="onboard_command", metavar="SUBCOMMAND")
    cal = sub.add_parser(
        "calibrate",
        help="write colour masks of an image and suggest HSV thresholds from samples",
        description="Write <out>/<object>_mask.png under the current thresholds; with "
        "--sample NAME:X,Y or NAME:X0,Y0,X1,Y1 (pixels), write <out>/<object>_suggested_mask.png "
        "and print a suggested [blobs.NAME] table to paste into the robot's config, or why "
        "the suggestion is refused (its mask covers over a third of the frame, or the agent "
        "finds nothing with it; exit 1). Ends with a summary of every object's mask and "
        "features.",
    )
    cal.add_argument("image", help="a photo of the field under the robot's lighting")
    cal.add_argument("--config", "-c", dest="calibrate_config", help="robot TOML (thresholds)")
    cal.add_argument("--sample", action="append", default=[], help="NAME:X,Y or NAME:X0,Y0,X1,Y1")
    cal.add_argument("--out", default="masks", help="folder for the mask PNGs (default: masks)")
    cal.set_defaults(handler=main_calibrate)


def load_config(path: str) -> OnboardConfig:
    """Load a robot TOML config.

    Raises:
        ConfigError: If the file is invalid (the link's own errors included).
    """
    try:
        return load_toml(path, OnboardConfig)
    except ConfigError:
        raise
    except ValueError as err:
        raise ConfigError(f"{path}: {err}") from err


def main_run(args: argparse.Namespace) -> int:
    """Run the agent until SIGTERM/SIGINT (or ``agent.max_frames``)."""
    if not args.config:
        raise UsageError("cvarl onboard: --config ROBOT.toml is required to run the agent")
    config = load_config(args.config)
    logger.info("onboard config: %s", to_mapping(config))
    # A missing or bad zenoh.config_file, or TLS files the router would refuse, stop here.
    checked = check_certificate(open_config(config.zenoh), config.robot)
    if checked is not None:
        logger.info("onboard: %s", checked)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    key = load_public_key(config.models.trainer_public_key)
    observed = {name: c.kind for name, c in config.blobs.colors().items()}
    store = ModelStore(
        config.models.dir,
        robot=config.robot,
        public_key=key,
        keep=config.models.keep,
        observed=observed,
    ).open()
    models = ModelManager(store, rng=np.random.default_rng(config.agent.seed))
    spool = Spool(
        config.spool.dir,
        segment_records=config.spool.segment_records,
        max_bytes=config.spool.max_bytes,
    ).open()
    link_cfg = dataclasses.replace(config.link, control_hz=float(config.camera.fps))
    with (
        Stream(
            robot=config.robot,
            zenoh_cfg=config.zenoh,
            spool_cfg=config.spool,
            spool=spool,
            models=models,
        ) as stream,
        MotorLink(link_cfg) as link,
        # Opened by the agent's loop: a camera that is not there yet is reported, not fatal.
        contextlib.closing(open_camera(config.camera)) as camera,
    ):
        # The simulated fleet serves a frame per ask, so it is read on the loop's thread.
        threaded = config.camera.source != "sim"
        agent = Agent(
            config,
            camera=camera,
            motors=link,
            models=models,
            stream=stream,
            threaded_camera=threaded,
        )
        try:
            frames = agent.run(max_frames=config.agent.max_frames, should_stop=stop.is_set)
        finally:
            agent.close()
    spool.close()
    logger.info("onboard: stopped after %d frames", frames)
    return 0


def main_calibrate(args: argparse.Namespace) -> int:
    """Write masks, print checked suggestions and a labelled summary.

    Returns:
        0, or 1 when a suggestion was refused (the report says why and what to do).
    """
    parsed = [(text, *parse_sample(text)) for text in args.sample]  # usage, before any file
    image = cv2.imread(args.image, cv2.IMREAD_COLOR)
    if image is None:
        raise ConfigError(f"{args.image}: not an image OpenCV can read")
    blobs = load_config(args.calibrate_config).blobs if args.calibrate_config else BlobsConfig()
    colors = blobs.colors()
    samples: dict[str, list[tuple[int, int, int, int]]] = {}
    for text, name, box in parsed:
        if name not in colors:
            raise UsageError(f"--sample {text!r}: unknown object; expected one of {sorted(colors)}")
        samples.setdefault(name, []).append(box)
    report = calibrate(image, blobs, samples, args.out)
    print(report.text)
    return 1 if report.refused else 0
