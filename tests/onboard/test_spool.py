import pytest

from cvarl.onboard.spool import Spool


def payload(seq):
    return f"{seq:06d}".encode() * 4


def test_append_pending_ack_releases_segments(tmp_path):
    with Spool(tmp_path, segment_records=10) as spool:
        for seq in range(35):
            spool.append("b1", seq, payload(seq))
        assert spool.stats().segments == 4 and spool.stats().records == 35
        assert [s for _, s, _ in spool.pending()] == list(range(35))
        assert spool.ack("b1", 19) == 2
        assert spool.stats().segments == 2
        assert [s for _, s, _ in spool.pending()] == list(range(20, 35))
        spool.ack("b1", 24)  # inside a segment: file stays, records released
        assert [s for _, s, _ in spool.pending(limit=3)] == [25, 26, 27]
        assert spool.stats().records == 10
        assert spool.first_seq("b1") == 25
        spool.ack("b1", 34)
        assert spool.stats().records == 0 and spool.stats().segments == 0
        assert list(tmp_path.glob("*.seg")) == []
        spool.append("b1", 35, payload(35))
        assert [s for _, s, _ in spool.pending()] == [35]


def test_payloads_survive_restart_and_torn_tail(tmp_path):
    with Spool(tmp_path, segment_records=100) as spool:
        for seq in range(5):
            spool.append("b1", seq, payload(seq))
    seg = next(tmp_path.glob("*.seg"))
    with open(seg, "ab") as f:
        f.write(b"\x10\x00\x00\x00garbage")  # a record cut by a power loss
    with Spool(tmp_path, segment_records=100) as spool:
        got = list(spool.pending())
        assert [(b, s) for b, s, _ in got] == [("b1", s) for s in range(5)]
        assert got[3][2] == payload(3)
        spool.append("b2", 0, payload(0))  # a new boot starts a new segment
        assert spool.stats().segments == 2
        assert {b for b, _, _ in spool.pending()} == {"b1", "b2"}
        spool.ack("b1", 4)
        assert [(b, s) for b, s, _ in spool.pending()] == [("b2", 0)]


def test_corrupt_record_ends_readable_part(tmp_path):
    with Spool(tmp_path, segment_records=100) as spool:
        for seq in range(5):
            spool.append("b1", seq, payload(seq))
    seg = next(tmp_path.glob("*.seg"))
    data = bytearray(seg.read_bytes())
    data[len(data) // 2] ^= 0xFF
    seg.write_bytes(bytes(data))
    with Spool(tmp_path) as spool:
        seqs = [s for _, s, _ in spool.pending()]
        assert seqs == list(range(len(seqs))) and 0 < len(seqs) < 5


def test_bounded_disk_drops_oldest_segment(tmp_path):
    record = len(payload(0)) + 16
    with Spool(tmp_path, segment_records=10, max_bytes=35 * record) as spool:
        for seq in range(100):
            spool.append("b1", seq, payload(seq))
            assert spool.stats().size_bytes <= 35 * record
        stats = spool.stats()
        assert stats.dropped_segments == 7 and stats.dropped_records == 70
        assert [s for _, s, _ in spool.pending()] == list(range(70, 100))


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="segment_records"):
        Spool(tmp_path, segment_records=0)
    with Spool(tmp_path) as spool, pytest.raises(ValueError, match="boot id"):
        spool.append("a.b", 0, b"x")
