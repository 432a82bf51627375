"""The simulated fleet's frame socket: the contract between ``sim/fleet.py`` and the camera.

A stream Unix socket per robot. The robot's camera sends one byte ``0x01``
(:data:`FRAME_REQUEST`) to ask for the next frame; the fleet answers with a 20-byte header
(:data:`FRAME_HEADER`), little-endian ``float64 t_s | uint32 height | uint32 width |
uint32 channels``, then height x width x channels bytes of BGR pixels, row-major. Both
sides import the constants from here, so the simulator needs no import of ``onboard``.
"""

from __future__ import annotations

import struct

__all__ = ["FRAME_HEADER", "FRAME_REQUEST"]

#: The frame header: t_s, height, width, channels.
FRAME_HEADER = struct.Struct("<dIII")
#: The request byte: "the next frame, please".
FRAME_REQUEST = b"\x01"
