import re
from pathlib import Path

import pytest
from fw_helpers import reference_crc16, trailer
from hypothesis import given, settings
from hypothesis import strategies as st

from cvarl.firmware_bridge.errors import FrameError
from cvarl.firmware_bridge.protocol import (
    ACK_NO_SESSION,
    ACK_OK,
    CRC_CHECK_VALUE,
    MAX_FRAME_BYTES,
    MAX_TTL_MS,
    Ack,
    Drive,
    Frame,
    FrameDecoder,
    Heartbeat,
    Hello,
    HelloReply,
    Stop,
    Telemetry,
    cobs_decode,
    cobs_encode,
    crc16,
    decode_frame,
    encode_frame,
)

PROTOCOL_MD = Path(__file__).parents[2] / "firmware_bridge" / "PROTOCOL.md"

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
seqs = st.integers(1, 0xFFFF)  # 0 is reserved
u32 = st.integers(0, 0xFFFFFFFF)
unit = st.sampled_from([-1, 0, 1])
messages = st.one_of(
    st.builds(Hello, nonce=u32),
    st.builds(Drive, v=unit, phi=unit, ttl_ms=st.integers(1, MAX_TTL_MS)),
    st.just(Heartbeat()),
    st.just(Stop()),
    st.builds(HelloReply, nonce=u32, fw_major=u8, fw_minor=u8, deadman_ms=st.integers(1, 0xFFFF)),
    st.builds(Ack, acked_seq=u16, status=st.sampled_from([ACK_OK, ACK_NO_SESSION])),
    st.builds(
        Telemetry,
        v=unit,
        phi=unit,
        state=st.integers(0, 3),
        fault_flags=u8,
        battery_mv=u16,
        uptime_ms=u32,
        applied_seq=u16,
    ),
)
frames = st.builds(Frame, seq=seqs, message=messages)


def wire(body: bytes) -> bytes:
    """A frame built by the test's own CRC, around any body (valid or not)."""
    stuffed = cobs_encode(body)
    return stuffed + trailer(reference_crc16(stuffed)) + b"\x00"


def test_crc_check_value_of_the_named_variant():
    assert crc16(b"123456789") == CRC_CHECK_VALUE == 0x29B1
    assert reference_crc16(b"123456789") == 0x29B1


@settings(deadline=None)
@given(st.binary(max_size=300))
def test_crc_matches_the_bitwise_reference(data):
    assert crc16(data) == reference_crc16(data)


# Cheshire & Baker's encoding, as tabulated on Wikipedia's COBS page (examples 1-10).
COBS_VECTORS = [
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255))),
    (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255))),
    (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
    (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01"),
]


@pytest.mark.parametrize(("data", "stuffed"), COBS_VECTORS)
def test_cobs_known_vectors(data, stuffed):
    assert cobs_encode(data) == stuffed
    assert cobs_decode(stuffed) == data


@settings(deadline=None)
@given(st.binary(max_size=700))
def test_cobs_round_trip(data):
    stuffed = cobs_encode(data)
    assert 0 not in stuffed
    assert len(stuffed) <= len(data) + 1 + len(data) // 254
    assert cobs_decode(stuffed) == data


@settings(deadline=None)
@given(frames)
def test_every_message_round_trips(frame):
    data = encode_frame(frame.message, frame.seq)
    assert data.endswith(b"\x00") and 0 not in data[:-1]
    assert len(data) - 1 <= MAX_FRAME_BYTES
    assert decode_frame(data[:-1]) == frame
    assert FrameDecoder().feed(data) == [frame]


@settings(deadline=None)
@given(frames)
def test_every_single_bit_flip_is_rejected(frame):
    data = encode_frame(frame.message, frame.seq)
    for bit in range(len(data) * 8):
        mutated = bytearray(data)
        mutated[bit // 8] ^= 1 << (bit % 8)
        decoder = FrameDecoder()
        assert decoder.feed(bytes(mutated) + b"\x00") == [], f"bit {bit} of {data.hex(' ')}"
        assert decoder.resyncs >= 1


@settings(deadline=None)
@given(frames)
def test_every_truncation_is_rejected(frame):
    data = encode_frame(frame.message, frame.seq)
    for length in range(1, len(data) - 1):
        decoder = FrameDecoder()
        assert decoder.feed(data[:length] + b"\x00") == [], f"{length} bytes of {data.hex(' ')}"
        assert decoder.resyncs == 1


def _feed_in_chunks(data: bytes, sizes: list[int]) -> tuple[FrameDecoder, list[Frame]]:
    decoder, out, start, index = FrameDecoder(), [], 0, 0
    while start < len(data):
        size = sizes[index % len(sizes)]
        out += decoder.feed(data[start : start + size])
        start, index = start + size, index + 1
    return decoder, out


def _assert_crc_right(frame: Frame, stream: bytes) -> None:
    data = encode_frame(frame.message, frame.seq)
    assert data in stream  # what was decoded is byte for byte what was on the wire
    assert data[-4:-1] == trailer(reference_crc16(data[:-4]))


@settings(deadline=None)
@given(st.binary(max_size=4000), st.lists(st.integers(1, 64), min_size=1, max_size=8))
def test_random_bytes_never_crash_and_never_yield_a_bad_crc(stream, sizes):
    decoder, out = _feed_in_chunks(stream, sizes)
    for frame in out:
        _assert_crc_right(frame, stream)
    assert decoder.frames == len(out)


@settings(deadline=None)
@given(
    st.lists(st.one_of(frames, st.binary(min_size=1, max_size=120)), max_size=30),
    st.lists(st.integers(1, 64), min_size=1, max_size=8),
)
def test_frames_survive_garbage_between_them(pieces, sizes):
    stream, expected = b"", []
    for piece in pieces:
        if isinstance(piece, Frame):
            stream += encode_frame(piece.message, piece.seq)
            expected.append(piece)
        else:
            stream += piece + b"\x00"  # garbage ending at a delimiter (a burst of noise)
    _, out = _feed_in_chunks(stream, sizes)
    assert out == expected
    for frame in out:
        _assert_crc_right(frame, stream)


GOOD = encode_frame(Drive(v=1, phi=0, ttl_ms=100), seq=5)

# (span without delimiter, reason, message pattern)
ERROR_TABLE = [
    (b"\x01" * (MAX_FRAME_BYTES + 1), "oversize", "expected at most 64"),
    (b"\x02\x01\x81\x81", "short", "expected at least 8"),
    (GOOD[:-2] + bytes([GOOD[-2] & 0x7F]), "crc", "CRC trailer"),
    (GOOD[:-2] + bytes([GOOD[-2] | 0x04]), "crc", "CRC trailer"),
    (bytes([GOOD[0] ^ 0x40]) + GOOD[1:-1], "crc", "CRC mismatch"),
    (b"\x09\x01\x02\x07\x01" + trailer(reference_crc16(b"\x09\x01\x02\x07\x01")), "cobs", "past"),
    (wire(b"\x02\x03\x01\x00")[:-1], "version", "protocol version 2: expected 1"),
    (wire(b"\x01\x7f\x01\x00")[:-1], "type", "message type 0x7f"),
    (wire(b"\x01\x02\x01\x00\x01\x00\x64")[:-1], "length", "Drive body of 7 bytes: expected 8"),
    (wire(b"\x01\x03\x01\x00\x00")[:-1], "length", "Heartbeat body of 5 bytes: expected 4"),
    (wire(b"\x01\x02\x01\x00\x02\x00\x64\x00")[:-1], "value", "v and phi in -1, 0, 1"),
    (
        wire(b"\x01\x02\x01\x00\x01\x00\x00\x00")[:-1],
        "value",
        r"ttl_ms: expected an int in 1\.\.1000",
    ),
    (wire(b"\x01\x02\x01\x00\x01\x00\xe9\x03")[:-1], "value", "got 1001"),
    (
        wire(b"\x01\x83\x01\x00" + bytes(11))[:-1],
        "length",
        "Telemetry body of 15 bytes: expected 16",
    ),
]


@pytest.mark.parametrize(("span", "reason", "pattern"), ERROR_TABLE)
def test_bad_frames_are_named_counted_and_skipped(span, reason, pattern):
    with pytest.raises(FrameError, match=pattern) as info:
        decode_frame(span)
    assert info.value.reason == reason
    decoder = FrameDecoder()
    assert decoder.feed(span + b"\x00" + GOOD) == [decode_frame(GOOD[:-1])]
    assert decoder.rejected()[reason] == 1 and decoder.resyncs == 1


def test_oversize_span_counted_once_across_feeds_then_resync():
    decoder = FrameDecoder()
    for _ in range(30):
        assert decoder.feed(b"\x55" * 10) == []
    assert decoder.feed(b"\x00" + GOOD) == [decode_frame(GOOD[:-1])]
    assert decoder.rejected()["oversize"] == 1


def test_garbage_glued_to_a_frame_costs_that_frame_only():
    decoder = FrameDecoder()
    out = decoder.feed(b"\x13\x37" + GOOD + GOOD)
    assert out == [decode_frame(GOOD[:-1])]
    assert decoder.resyncs == 1


def test_encoder_refuses_bad_values():
    with pytest.raises(ValueError, match="v and phi"):
        Drive(v=2, phi=0, ttl_ms=100)
    with pytest.raises(ValueError, match="ttl_ms"):
        Drive(v=1, phi=0, ttl_ms=MAX_TTL_MS + 1)
    with pytest.raises(ValueError, match="seq expected"):
        encode_frame(Heartbeat(), seq=0x10000)
    with pytest.raises(ValueError, match="protocol message"):
        encode_frame(Frame(seq=1, message=Stop()), seq=1)


def _doc_hex(label: str) -> bytes:
    match = re.search(rf"{label}:\s*`([0-9a-f ]+)`", PROTOCOL_MD.read_text(encoding="utf-8"))
    assert match, f"PROTOCOL.md has no '{label}: `..`' line"
    return bytes.fromhex(match.group(1))


def test_worked_example_in_protocol_md_is_byte_exact():
    message, seq = Drive(v=1, phi=-1, ttl_ms=100), 7
    wire_bytes = _doc_hex("Wire frame")
    assert encode_frame(message, seq) == wire_bytes
    assert _doc_hex("Body") == b"\x01\x02\x07\x00\x01\xff\x64\x00"
    assert cobs_encode(_doc_hex("Body")) == _doc_hex("Stuffed")
    assert crc16(_doc_hex("Stuffed")) == int.from_bytes(_doc_hex("CRC"), "big")
    assert decode_frame(wire_bytes[:-1]) == Frame(seq=seq, message=message)


def test_example_table_in_protocol_md_is_byte_exact():
    text = PROTOCOL_MD.read_text(encoding="utf-8")
    rows = re.findall(r"^\| [A-Z_]+ [^|]*\| `([0-9a-f ]+)` \|$", text, flags=re.M)
    expected = [
        Hello(0x12345678),
        Heartbeat(),
        Stop(),
        HelloReply(0x12345678, 1, 0, 250),
        Ack(7, ACK_OK),
        Telemetry(
            v=1, phi=-1, state=0, fault_flags=0, battery_mv=12000, uptime_ms=123456, applied_seq=7
        ),
    ]
    assert [bytes.fromhex(row) for row in rows] == [encode_frame(m, seq=3) for m in expected]
