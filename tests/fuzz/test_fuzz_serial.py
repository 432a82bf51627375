"""The serial parser (framing + protocol decode), fuzzed with generated and mutated frames.

Every case is a byte stream (hypothesis draws the mutation, the frames and a seed for the
mutation's bytes): a real frame of each message type mutated one way (bit flips,
truncation, a wrong CRC trailer, a body of the wrong length or with a bad header or fields
under a correct CRC, random stuffed bytes, an overlong span, garbage with delimiters in
it), a delimiter, then a good frame. It is fed to a :class:`FrameDecoder` in random chunks.
Checked per case: no exception escapes; every span is dropped and counted under the reason
an oracle written from PROTOCOL.md section 3 gives (or decodes, when the oracle says it is
valid), so the decoder's counters equal the oracle's; and the good frame after it decodes.

Quick: 300 cases (``make test``); full: 10,000 (``make reliability``).
"""

import random
from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reliability import SCALES, record

from cvarl.firmware_bridge.errors import FrameError
from cvarl.firmware_bridge.protocol import (
    FRAME_ERROR_REASONS,
    MAX_FRAME_BYTES,
    Ack,
    Drive,
    FrameDecoder,
    Heartbeat,
    Hello,
    HelloReply,
    Stop,
    Telemetry,
    cobs_encode,
    crc16,
    decode_frame,
    encode_frame,
)

pytestmark = [pytest.mark.reliability, pytest.mark.timeout(600)]

#: One real frame of each type (PROTOCOL.md section 7's examples and kin), span only.
GOOD = [
    encode_frame(message, seq)[:-1]
    for message, seq in [
        (Hello(0x12345678), 3),
        (Drive(1, -1, 100), 7),
        (Heartbeat(), 3),
        (Stop(), 0xFFFF),
        (HelloReply(0x12345678, 1, 0, 250), 3),
        (Ack(7, 0), 3),
        (Telemetry(1, -1, 0, 0, 12000, 123456, 7), 3),
        (Drive(0, 0, 1000), 0x0100),
    ]
]
#: Payload bytes per type (PROTOCOL.md section 4).
PAYLOAD = {0x01: 4, 0x02: 4, 0x03: 0, 0x04: 0, 0x81: 8, 0x82: 3, 0x83: 12}
MUTATIONS = ("flip", "truncate", "trailer", "resize", "header", "fields", "stuffed", "overlong")


def _i8(byte):
    return byte - 256 if byte > 127 else byte


def _u16(body, at):
    return body[at] | body[at + 1] << 8


def reference_unstuff(stuffed):
    """COBS decode as PROTOCOL.md section 2 words it; None if a code points past the end."""
    out, i, n = bytearray(), 0, len(stuffed)
    while i < n:
        code = stuffed[i]
        if i + code > n:
            return None
        out += stuffed[i + 1 : i + code]
        i += code
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def _fields_ok(kind, p):
    if kind == 0x02:
        return _i8(p[0]) in (-1, 0, 1) and _i8(p[1]) in (-1, 0, 1) and 1 <= _u16(p, 2) <= 1000
    if kind == 0x81:
        return _u16(p, 6) >= 1
    if kind == 0x82:
        return p[2] in (0, 1)
    if kind == 0x83:
        return _i8(p[0]) in (-1, 0, 1) and _i8(p[1]) in (-1, 0, 1) and p[2] <= 3
    return True


def reference_reason(span):
    """The drop reason of one span by PROTOCOL.md section 3's table, or None if valid."""
    n = len(span)
    if n > MAX_FRAME_BYTES:
        return "oversize"
    if n < 8:
        return "short"
    t0, t1, t2 = span[-3:]
    if not (t0 & 0x80 and t1 & 0x80 and t2 & 0xFC == 0x80):
        return "crc"
    if (t0 & 0x7F) | (t1 & 0x7F) << 7 | (t2 & 0x03) << 14 != crc16(span[:-3]):
        return "crc"
    body = reference_unstuff(span[:-3])
    if body is None:
        return "cobs"
    if len(body) < 4:
        return "short"
    if body[0] != 1:
        return "version"
    if body[1] not in PAYLOAD:
        return "type"
    if len(body) != 4 + PAYLOAD[body[1]]:
        return "length"
    if _u16(body, 2) == 0 or not _fields_ok(body[1], body[4:]):
        return "value"
    return None


def _trailer(crc):
    return bytes((0x80 | crc & 0x7F, 0x80 | crc >> 7 & 0x7F, 0x80 | crc >> 14))


def _wire_span(body):
    """A span around any body with a correct trailer."""
    stuffed = cobs_encode(body)
    return stuffed + _trailer(crc16(stuffed))


def _body(span):
    return reference_unstuff(span[:-3])


def _bytes(rnd, low, high, *, zeros=True):
    data = rnd.randbytes(rnd.randint(low, high))
    return data if zeros else data.replace(b"\0", b"\x55")


def mutate(kind, good, rnd):
    """Return ``good`` (a span) mutated by ``kind``, with no delimiter after it."""
    if kind == "flip":  # 1 to 3 bits flipped anywhere in the span
        data = bytearray(good)
        for bit in rnd.sample(range(8 * len(good)), rnd.randint(1, 3)):
            data[bit // 8] ^= 1 << bit % 8
        return bytes(data)
    if kind == "truncate":
        return good[: rnd.randrange(len(good))]
    if kind == "trailer":  # any three bytes for the trailer
        return good[:-3] + _bytes(rnd, 3, 3)
    body = _body(good)
    if kind == "resize":  # cut and/or grown, under a correct CRC
        return _wire_span(body[: rnd.randint(0, len(body))] + _bytes(rnd, 0, 12))
    if kind == "header":  # any version, type and seq, under a correct CRC
        return _wire_span(_bytes(rnd, 4, 4) + body[4:])
    if kind == "fields":  # any payload of the right length, under a correct CRC
        return _wire_span(body[:4] + _bytes(rnd, len(body) - 4, len(body) - 4))
    if kind == "stuffed":  # any stuffed bytes, under a correct CRC
        stuffed = _bytes(rnd, 1, 20, zeros=False)
        return stuffed + _trailer(crc16(stuffed))
    if rnd.random() < 0.5:  # overlong: past the limit, or garbage with delimiters in it
        return _bytes(rnd, MAX_FRAME_BYTES + 1, 300, zeros=False)
    return _bytes(rnd, 0, 200)


@pytest.mark.parametrize("scale", SCALES)
def test_fuzz_serial_parser(scale):
    tally = Counter()
    expected = Counter()
    kinds = Counter()
    crashes = []

    @settings(
        max_examples=scale.pick(300, 10_000),
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(
        kind=st.sampled_from(MUTATIONS),
        bad=st.sampled_from(GOOD),
        good=st.sampled_from(GOOD),
        seed=st.integers(0, 2**32 - 1),
    )
    def one(kind, bad, good, seed):
        rnd = random.Random(seed)  # the mutation's bytes: one draw keeps a case cheap
        prefix = _bytes(rnd, 0, 40)
        cuts = [rnd.randint(1, 64) for _ in range(rnd.randint(0, 8))]
        stream = prefix + b"\x00" + mutate(kind, bad, rnd) + b"\x00" + good + b"\x00"
        decoder = FrameDecoder()
        frames, at = [], 0
        try:
            for size in [*cuts, len(stream)]:
                frames += decoder.feed(stream[at : at + size])
                at += size
        except Exception as err:
            crashes.append(repr(err))
            raise
        want = Counter()
        valid = []
        for span in stream.split(b"\x00"):
            if not span:
                continue
            reason = reference_reason(span)
            if reason is None:
                valid.append(decode_frame(span))
            else:
                want[reason] += 1
                if len(span) <= MAX_FRAME_BYTES:  # a span's own drop names the same reason
                    with pytest.raises(FrameError) as err:
                        decode_frame(span)
                    assert err.value.reason == reason, (span.hex(), err.value)
        got = Counter({r: n for r, n in decoder.rejected().items() if n})
        assert got == want, (kind, stream.hex())
        assert frames == valid and frames and frames[-1] == decode_frame(good)
        tally.update(got)
        expected.update(want)
        kinds[kind] += 1

    one()
    cases = sum(kinds.values())
    assert not crashes and cases >= scale.pick(300, 10_000) and tally == expected
    drops = ", ".join(f"{r} {tally[r]}" for r in FRAME_ERROR_REASONS)
    promise = "bad input never crashes the serial parser"
    record(promise, "cases run / exceptions", f"{cases} / {len(crashes)}",
           limit="0 exceptions", scale=scale)  # fmt: skip
    record(promise, "spans dropped, by reason (all as PROTOCOL.md names them)", drops,
           limit="= oracle", scale=scale)  # fmt: skip
    record(promise, "good frame after each bad one decoded", f"{cases} / {cases}",
           limit="= cases", scale=scale)  # fmt: skip
    assert set(kinds) == set(MUTATIONS), kinds  # every mutation was tried
    for reason in FRAME_ERROR_REASONS:
        assert tally[reason] > 0 or scale.quick, f"no case dropped as {reason}: {tally}"
