"""A durable on-disk spool of ObsAction records, in segment files, released by trainer acks.

Every record is appended here before it is published; the trainer's ack (highest contiguous
seq stored for a boot) lets whole segments go, and after an outage the robot resends what
is still held (the trainer deduplicates by (robot, boot, seq)).

Layout: one folder; segment files ``<boot>.<first_seq:012d>.seg``, each a run of records

    uint32 payload length | int64 seq | uint32 crc32(payload) | payload

(little-endian). A torn record at the end of a file (power cut mid-write) ends that file's
readable records; a reopened spool starts a new segment, so it never appends after one.

Writes go to the OS page cache at once (``flush``) and to the disk when a segment is
closed or :meth:`Spool.sync` is called (the stream's worker does it once a second); one
fsync per record would cost 60x (docs/DESIGN.md, "Measured pitfalls"). Disk use is bounded by
``max_bytes``: when the bound is passed the oldest segment is dropped and counted; nothing
here ever waits for the network.

Not thread-safe: one thread (the stream worker) owns a spool.
"""

from __future__ import annotations

import logging
import os
import re
import struct
import zlib
from collections.abc import Collection, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

__all__ = ["Spool", "SpoolStats"]

logger = logging.getLogger(__name__)

_HEADER = struct.Struct("<IqI")
_NAME = re.compile(r"^(?P<boot>[0-9A-Za-z_-]+)\.(?P<seq>\d{12})\.seg$")
_MAX_RECORD_BYTES = 16 * 1024 * 1024


@dataclass
class _Segment:
    path: Path
    boot: str
    first_seq: int
    last_seq: int
    records: int
    size_bytes: int


@dataclass(frozen=True, kw_only=True)
class SpoolStats:
    """Counters of a spool.

    Attributes:
        records: Records held and not yet released by an ack.
        size_bytes: Bytes on disk.
        segments: Segment files on disk.
        dropped_segments: Segments dropped because the spool was full.
        dropped_records: Records lost with them.
    """

    records: int
    size_bytes: int
    segments: int
    dropped_segments: int
    dropped_records: int


class Spool:
    """Append-only segment files of (boot, seq, payload) records.

    Args:
        directory: The spool folder (created if missing).
        segment_records: Records per segment file before a new one starts.
        max_bytes: Bound on the bytes on disk; the oldest segments are dropped past it.
    """

    def __init__(
        self, directory: str | Path, *, segment_records: int = 500, max_bytes: int = 64 << 20
    ) -> None:
        if segment_records < 1 or max_bytes < 1:
            raise ValueError(
                f"Spool: segment_records and max_bytes must be >= 1, got "
                f"{segment_records}, {max_bytes}"
            )
        self.directory = Path(directory)
        self.segment_records = segment_records
        self.max_bytes = max_bytes
        self._segments: list[_Segment] = []
        self._acked: dict[str, int] = {}
        self._file: BinaryIO | None = None
        self._dropped_segments = 0
        self._dropped_records = 0

    def __repr__(self) -> str:
        return f"Spool({str(self.directory)!r})"

    def open(self) -> Spool:
        """Create the folder and index the segments already on disk."""
        self.directory.mkdir(parents=True, exist_ok=True)
        found = []
        for path in self.directory.iterdir():
            match = _NAME.match(path.name)
            if match is None:
                continue
            segment = self._scan(path, match["boot"], int(match["seq"]))
            if segment is None:
                path.unlink()
            else:
                found.append(segment)
        found.sort(key=lambda s: (s.path.stat().st_mtime_ns, s.first_seq))
        self._segments = found
        if found:
            logger.info("%s: %d records in %d segments from earlier runs", self, *self._count())
        return self

    def _count(self) -> tuple[int, int]:
        return sum(s.records for s in self._segments), len(self._segments)

    def close(self) -> None:
        """Sync and close the open segment."""
        if self._file is not None:
            self._sync_file()
            self._file.close()
            self._file = None

    def __enter__(self) -> Spool:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _scan(self, path: Path, boot: str, first_seq: int) -> _Segment | None:
        records, last_seq, good_bytes = 0, first_seq - 1, 0
        for seq, _payload, end in self._read(path):
            records, last_seq, good_bytes = records + 1, seq, end
        if records == 0:
            return None
        if good_bytes != path.stat().st_size:
            logger.warning("%s: %s has a torn tail; kept %d records", self, path.name, records)
            os.truncate(path, good_bytes)
        return _Segment(path, boot, first_seq, last_seq, records, good_bytes)

    @staticmethod
    def _read(path: Path) -> Iterator[tuple[int, bytes, int]]:
        """Yield (seq, payload, end offset) of each intact record of a segment file."""
        data = path.read_bytes()
        offset = 0
        while offset + _HEADER.size <= len(data):
            length, seq, crc = _HEADER.unpack_from(data, offset)
            start = offset + _HEADER.size
            payload = data[start : start + length]
            if length > _MAX_RECORD_BYTES or len(payload) != length:
                return
            if zlib.crc32(payload) != crc:
                return
            offset = start + length
            yield seq, payload, offset

    def append(self, boot: str, seq: int, payload: bytes) -> None:
        """Append one record; start a new segment when the open one is full or of another boot.

        Args:
            boot: The record's boot id (letters, digits, ``_`` or ``-``).
            seq: Its seq, increasing within a boot.
            payload: The encoded ObsAction.
        """
        current = self._segments[-1] if self._file is not None else None
        if current is None or current.boot != boot or current.records >= self.segment_records:
            self._roll(boot, seq)
            current = self._segments[-1]
        record = _HEADER.pack(len(payload), seq, zlib.crc32(payload)) + payload
        assert self._file is not None
        self._file.write(record)
        self._file.flush()
        current.records += 1
        current.last_seq = seq
        current.size_bytes += len(record)
        self._enforce_bound()

    def _roll(self, boot: str, seq: int) -> None:
        if not _NAME.match(f"{boot}.{0:012d}.seg"):
            raise ValueError(f"Spool: boot id {boot!r}: expected letters, digits, '_' or '-'")
        self.close()
        path = self.directory / f"{boot}.{seq:012d}.seg"
        self._file = open(path, "ab")  # noqa: SIM115 - held open across appends
        self._segments.append(_Segment(path, boot, seq, seq - 1, 0, 0))
        self._sync_dir()

    def _sync_file(self) -> None:
        if self._file is not None:
            self._file.flush()
            os.fsync(self._file.fileno())

    def _sync_dir(self) -> None:
        fd = os.open(self.directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

    def sync(self) -> None:
        """Push the open segment to the disk (fsync)."""
        self._sync_file()

    def _enforce_bound(self) -> None:
        while len(self._segments) > 1 and self._size() > self.max_bytes:
            oldest = self._segments.pop(0)
            oldest.path.unlink(missing_ok=True)
            self._dropped_segments += 1
            self._dropped_records += oldest.records
            logger.warning(
                "%s: full (> %d bytes): dropped segment %s with %d records",
                self,
                self.max_bytes,
                oldest.path.name,
                oldest.records,
            )

    def _size(self) -> int:
        return sum(s.size_bytes for s in self._segments)

    def ack(self, boot: str, seq: int) -> int:
        """Release every record of ``boot`` with seq <= ``seq``.

        Returns:
            How many segment files were deleted.
        """
        if seq <= self._acked.get(boot, -1):
            return 0
        self._acked[boot] = seq
        keep, deleted = [], 0
        for segment in self._segments:
            if segment.boot == boot and segment.last_seq <= seq:
                if self._file is not None and segment is self._segments[-1]:
                    self._file.close()
                    self._file = None
                segment.path.unlink(missing_ok=True)
                deleted += 1
            else:
                keep.append(segment)
        self._segments = keep
        if deleted:
            self._sync_dir()
        return deleted

    def acked(self, boot: str) -> int:
        """Return the highest acked seq of a boot, -1 when none."""
        return self._acked.get(boot, -1)

    def first_seq(self, boot: str) -> int | None:
        """Return the lowest seq still held for a boot and not acked, ``None`` if none."""
        acked = self._acked.get(boot, -1)
        for segment in self._segments:
            if segment.boot == boot and segment.last_seq > acked:
                return max(segment.first_seq, acked + 1)
        return None

    def last_seqs(self) -> dict[str, int]:
        """Return, per boot held, the highest seq appended."""
        last: dict[str, int] = {}
        for segment in self._segments:
            if segment.records:
                last[segment.boot] = max(last.get(segment.boot, -1), segment.last_seq)
        return last

    def pending(
        self,
        *,
        limit: int | None = None,
        after: Mapping[str, int] | None = None,
        boots: Collection[str] | None = None,
    ) -> Iterator[tuple[str, int, bytes]]:
        """Yield (boot, seq, payload) of every held record not yet acked, oldest first.

        Args:
            limit: Stop after this many records.
            after: Per boot, a seq already handled: only later records of that boot are
                yielded, and segments wholly at or below it are not read (a resend cursor).
            boots: Only these boots' records; ``None``: every boot's.
        """
        if self._file is not None:
            self._file.flush()
        count = 0
        for segment in list(self._segments):
            if boots is not None and segment.boot not in boots:
                continue
            floor = self._acked.get(segment.boot, -1)
            if after is not None:
                floor = max(floor, after.get(segment.boot, -1))
            if segment.last_seq <= floor:
                continue
            for seq, payload, _end in self._read(segment.path):
                if seq <= floor:
                    continue
                if limit is not None and count >= limit:
                    return
                count += 1
                yield segment.boot, seq, payload

    def stats(self) -> SpoolStats:
        """Return the spool's counters."""
        held = 0
        for segment in self._segments:
            acked = self._acked.get(segment.boot, -1)
            if segment.last_seq > acked:
                held += segment.last_seq - max(segment.first_seq - 1, acked)
        return SpoolStats(
            records=held,
            size_bytes=self._size(),
            segments=len(self._segments),
            dropped_segments=self._dropped_segments,
            dropped_records=self._dropped_records,
        )
