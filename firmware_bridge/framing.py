"""The byte layer of the motor link protocol: COBS stuffing and the frame's CRC-16.

No I/O and nothing about messages; ``protocol`` builds frames from these.

References:
    S. Cheshire and M. Baker, "Consistent Overhead Byte Stuffing", IEEE/ACM Trans.
    Networking 7(2), 1999. The CRC parameters follow the Williams model as catalogued in
    Greg Cook's "Catalogue of parametrised CRC algorithms" (CRC-16/IBM-3740).
"""

from __future__ import annotations

import binascii

from cvarl.firmware_bridge.errors import FrameError

__all__ = ["CRC_CHECK_VALUE", "cobs_decode", "cobs_encode", "crc16", "unstuff"]

#: CRC-16/IBM-3740 of the ASCII bytes "123456789".
CRC_CHECK_VALUE = 0x29B1


def crc16(data: bytes) -> int:
    """Return the CRC-16/IBM-3740 of ``data``.

    Parameters (Williams model): width 16, poly 0x1021, init 0xFFFF, refin false, refout
    false, xorout 0x0000, check 0x29B1, residue 0x0000. ``binascii.crc_hqx`` computes
    exactly this register update in C.

    Args:
        data: The bytes to check.

    Returns:
        The CRC, 0..0xFFFF.
    """
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """Stuff ``data`` by Consistent Overhead Byte Stuffing (Cheshire and Baker, 1999).

    Args:
        data: Any bytes.

    Returns:
        The stuffed bytes, free of 0x00, without the delimiter; one byte longer than
        ``data`` for inputs under 254 bytes.
    """
    out = bytearray()
    pieces = bytes(data).split(b"\x00")
    last = len(pieces) - 1
    for index, piece in enumerate(pieces):
        start = 0
        while len(piece) - start >= 254:
            out.append(0xFF)
            out += piece[start : start + 254]
            start += 254
        rest = piece[start:]
        if index == last and not rest and piece:
            break  # a final full block needs no empty group after it
        out.append(len(rest) + 1)
        out += rest
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Undo :func:`cobs_encode`, strictly.

    Args:
        data: Stuffed bytes without the delimiter.

    Returns:
        The original bytes.

    Raises:
        FrameError: With reason ``"cobs"`` if ``data`` is empty, holds a 0x00, or a code
            byte points past its end.
    """
    return bytes(unstuff(data))


def unstuff(data: bytes) -> bytearray:
    """Undo :func:`cobs_encode` into a new bytearray (the decoder's fast path).

    Raises:
        FrameError: As :func:`cobs_decode`.
    """
    # Fast path: the output is ``data`` without its first byte, with each later code byte
    # turned into the 0x00 it stands for. A 0xFF code (no implied zero) takes the general path.
    n = len(data)
    if n == 0 or 0 in data:
        raise FrameError("cobs", f"COBS: {n} stuffed bytes empty or holding 0x00")
    out = bytearray(data)
    i = 0
    while True:
        code = data[i]
        end = i + code
        if end >= n:
            if end > n:
                raise _past_end(code, i, n)
            del out[0]
            return out
        if code == 0xFF:
            return _unstuff_with_full_blocks(data)
        out[end] = 0
        i = end


def _past_end(code: int, offset: int, n: int) -> FrameError:
    return FrameError(
        "cobs", f"COBS: code byte {code} at offset {offset} points past the end ({n} bytes)"
    )


def _unstuff_with_full_blocks(data: bytes) -> bytearray:
    out = bytearray()
    n = len(data)
    i = 0
    while i < n:
        code = data[i]
        end = i + code
        if end > n:
            raise _past_end(code, i, n)
        out += data[i + 1 : end]
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return out
