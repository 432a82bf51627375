"""The trainer side's commands: ``cvarl keys``.

Examples:
    cvarl keys init /etc/cvarl/keys
"""

from __future__ import annotations

import argparse
import logging
from typing import Any

from cvarl.offboard.trainer.keyfiles import init_keys

__all__ = ["register"]

logger = logging.getLogger(__name__)


def _keys_init(args: argparse.Namespace) -> int:
    private_path, public_path = init_keys(args.dir, force=args.force)
    print(f"private key: {private_path} (mode 600; keep it on the trainer)")
    print(f"public key:  {public_path} (give it to every robot: models.trainer_public_key)")
    return 0


def register(subparsers: Any) -> None:
    """Add ``keys`` to the ``cvarl`` parser."""
    keys = subparsers.add_parser(
        "keys", help="the trainer's signing keys", description="The trainer's Ed25519 key pair."
    )
    sub = keys.add_subparsers(dest="keys_command", metavar="COMMAND", required=True)
    init = sub.add_parser(
        "init",
        help="make the Ed25519 key pair",
        description="Write DIR/trainer.key (0600) and DIR/trainer.pub.",
    )
    init.add_argument("dir", help="folder for trainer.key and trainer.pub")
    init.add_argument("--force", action="store_true", help="replace an existing pair")
    init.set_defaults(handler=_keys_init)
