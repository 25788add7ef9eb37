"""MCAP files of many messages, written a chunk at a time instead of a message at a time.

``mcap``'s :class:`mcap.writer.Writer` spends about 8 µs of Python per message (a record
object, a message-index entry, a dozen ``struct`` calls); a 60 s program at 1 kHz has 300 000
messages.  :func:`write_mcap` writes the same file, byte for byte (tested): the header,
schema, channel, chunk, index, statistics, summary and footer records are ``mcap``'s own
record types, serialised by ``mcap``; only the message records and the message indexes, which
are fixed layouts of integers and the message bytes (MCAP specification, "Message" and
"Message Index"), are laid out here for a whole chunk at once.

The file has the layout ``mcap``'s writer gives it with every index, the statistics, the
summary offsets and CRCs enabled: the header, the metadata records, then the chunks (the
first also holds every schema and channel) each followed by its message indexes, and the
summary.  A chunk is closed after the message that takes it over ``chunk_size`` bytes.
Messages are written in log-time order; messages of equal log time in the order of the
:class:`Stream` s they belong to.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np
from numba import njit

MESSAGE_HEAD = 31
"""Bytes of a message record before its data: opcode, record length, channel id, sequence, log
time and publish time."""
_HEAD = np.dtype(
    [("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
     ("log_time", "<u8"), ("publish_time", "<u8")]
)  # fmt: skip
COMPRESSIONS = ("zstd", "lz4", "")
"""Chunk compressions: the MCAP names (``""`` uncompressed)."""


@dataclass(frozen=True, eq=False)
class Messages:
    """The bytes of n messages, stored end to end: message k is ``data[offsets[k]:offsets[k + 1]]``.

    Attributes
    ----------
    data : numpy.ndarray
        (B,) uint8, every message's bytes in order.
    offsets : numpy.ndarray
        (n + 1,) int64 start of each message in ``data``, then its length.
    """

    data: np.ndarray
    offsets: np.ndarray

    @classmethod
    def rows(cls, rows: np.ndarray) -> Messages:
        """n messages of equal length, one per row of an (n, w) uint8 array."""
        n, width = rows.shape
        return cls(np.ascontiguousarray(rows).reshape(-1), np.arange(n + 1, dtype=np.int64) * width)

    @classmethod
    def of(cls, items: list[bytes]) -> Messages:
        """Messages given one by one."""
        sizes = np.fromiter((len(b) for b in items), dtype=np.int64, count=len(items))
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        return cls(np.frombuffer(b"".join(items), dtype=np.uint8), offsets)

    def __len__(self) -> int:
        return self.offsets.size - 1

    def __getitem__(self, k: int) -> bytes:
        if not 0 <= k < len(self):
            raise IndexError(f"message {k} of {len(self)}")
        return self.data[self.offsets[k] : self.offsets[k + 1]].tobytes()

    def __iter__(self) -> Iterator[bytes]:
        return (self[k] for k in range(len(self)))


@dataclass(frozen=True)
class Channel:
    """A channel and its schema.

    Attributes
    ----------
    topic, message_encoding : str
        E.g. ``"/tf"``, ``"cdr"``.
    schema_name, schema_encoding : str
        E.g. ``"tf2_msgs/msg/TFMessage"``, ``"ros2msg"``.
    schema : bytes
        The schema's text.
    metadata : dict[str, str]
        The channel's metadata (e.g. ROS 2 QoS profiles).
    """

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema: bytes
    metadata: dict[str, str]


@dataclass(frozen=True, eq=False)
class Stream:
    """The messages of one channel.

    Attributes
    ----------
    channel : int
        Index into the file's channels.
    log_time_ns : numpy.ndarray
        (n,) log times (ns, non-negative); the publish times are the same.
    sequence : numpy.ndarray
        (n,) sequence numbers.
    messages : Messages
        The n messages' bytes.
    """

    channel: int
    log_time_ns: np.ndarray
    sequence: np.ndarray
    messages: Messages


@njit(cache=True, nogil=True)
def _copy_pieces(out: np.ndarray, source: np.ndarray, start: np.ndarray, size: np.ndarray) -> None:
    """Write ``source[start[k]:start[k] + size[k]]`` for every k, end to end, into ``out``."""
    at = 0
    for k in range(start.size):
        for j in range(size[k]):
            out[at + j] = source[start[k] + j]
        at += size[k]


def _compress(data: bytes, compression: str) -> bytes:
    """``data`` compressed as ``mcap``'s writer compresses a chunk."""
    if compression == "zstd":
        import zstandard

        return zstandard.compress(data)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.compress(data)
    return data


def write_mcap(
    fh: BinaryIO,
    *,
    profile: str,
    library: str,
    channels: list[Channel],
    streams: list[Stream],
    metadata: dict[str, dict[str, str]],
    compression: str = "zstd",
    chunk_size: int = 1024 * 1024,
) -> None:
    """Write an MCAP file to the binary stream ``fh`` (positioned at its start).

    Parameters
    ----------
    fh : BinaryIO
        The output; it is not closed.
    profile, library : str
        The header's profile (e.g. ``"ros2"``) and writing library.
    channels : list[Channel]
        The channels, with ids 1, 2, …; each has its own schema, of the same id.
    streams : list[Stream]
        Every message, grouped by channel (the tie order of equal log times).
    metadata : dict[str, dict[str, str]]
        Metadata records: name → key-value pairs.
    compression : {"zstd", "lz4", ""}
        Chunk compression.
    chunk_size : int
        Bytes of uncompressed records after which a chunk is closed.
    """
    try:
        from mcap.data_stream import RecordBuilder
        from mcap.opcode import Opcode
        from mcap.records import Channel as ChannelRecord
        from mcap.records import (
            Chunk,
            ChunkIndex,
            DataEnd,
            Footer,
            Header,
            Metadata,
            MetadataIndex,
            Schema,
            Statistics,
            SummaryOffset,
        )
        from mcap.writer import MCAP0_MAGIC
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "writing MCAP needs the optional 'mcap' package: pip install 'rehabplan[ros]'"
        ) from exc

    if compression not in COMPRESSIONS:
        raise ValueError(f"compression: expected one of {COMPRESSIONS}, got {compression!r}")
    schemas = [
        Schema(id=k + 1, name=c.schema_name, encoding=c.schema_encoding, data=c.schema)
        for k, c in enumerate(channels)
    ]
    channel_records = [
        ChannelRecord(
            id=k + 1,
            topic=c.topic,
            message_encoding=c.message_encoding,
            schema_id=k + 1,
            metadata=c.metadata,
        )
        for k, c in enumerate(channels)
    ]
    # every message in file order: log time, then stream order
    log_time = np.concatenate([s.log_time_ns for s in streams]).astype(np.int64)
    if log_time.size == 0 or np.any(log_time < 0):
        raise ValueError("an MCAP file needs messages with non-negative log times")
    order = np.argsort(log_time, kind="stable")
    log_time = log_time[order]
    channel_id = np.concatenate(
        [np.full(len(s.messages), s.channel + 1, dtype=np.int64) for s in streams]
    )[order]
    sequence = np.concatenate([s.sequence for s in streams]).astype(np.int64)[order]
    data_start = np.concatenate(
        [
            s.messages.offsets[:-1] + base
            for s, base in zip(
                streams, np.cumsum([0] + [s.messages.data.size for s in streams[:-1]])
            )
        ]
    )[order]
    data_size = np.concatenate([np.diff(s.messages.offsets) for s in streams])[order]
    n = log_time.size
    heads = np.empty(n, dtype=_HEAD)
    heads["op"] = Opcode.MESSAGE
    heads["length"] = 22 + data_size
    heads["channel"] = channel_id
    heads["sequence"] = sequence
    heads["log_time"] = log_time
    heads["publish_time"] = log_time
    # one source, the heads then the data, and each record as two pieces of it
    source = np.concatenate([heads.view(np.uint8), *(s.messages.data for s in streams)])
    piece_start = np.column_stack(
        [np.arange(n, dtype=np.int64) * MESSAGE_HEAD, n * MESSAGE_HEAD + data_start]
    ).reshape(-1)
    piece_size = np.column_stack([np.full(n, MESSAGE_HEAD, dtype=np.int64), data_size]).reshape(-1)
    record_end = np.cumsum(MESSAGE_HEAD + data_size)  # in the stream of message records

    builder = RecordBuilder()
    fh.write(MCAP0_MAGIC)
    Header(profile=profile, library=library).write(builder)
    fh.write(builder.end())
    metadata_indexes = []
    for name, pairs in metadata.items():
        offset = fh.tell()
        Metadata(name=name, metadata=pairs).write(builder)
        record = builder.end()
        fh.write(record)
        metadata_indexes.append(MetadataIndex(offset=offset, length=len(record), name=name))
    for schema, channel in zip(schemas, channel_records):
        schema.write(builder)
        channel.write(builder)
    prefix = builder.end()  # the first chunk's schemas and channels, each schema first
    chunk_indexes = []
    first = 0
    while first < n:
        before = record_end[first - 1] if first else 0
        # close the chunk after the first message that takes it over chunk_size
        last = int(np.searchsorted(record_end, chunk_size - len(prefix) + before, side="right"))
        stop = min(last + 1, n)
        body = np.empty(len(prefix) + int(record_end[stop - 1] - before), dtype=np.uint8)
        body[: len(prefix)] = np.frombuffer(prefix, dtype=np.uint8)
        _copy_pieces(
            body[len(prefix) :],
            source,
            piece_start[2 * first : 2 * stop],
            piece_size[2 * first : 2 * stop],
        )
        raw = body.tobytes()
        start_at = len(prefix) + np.concatenate([[0], record_end[first : stop - 1] - before])
        times = log_time[first:stop]
        chunk = Chunk(
            compression=compression,
            data=_compress(raw, compression),
            message_start_time=int(times.min()),
            message_end_time=int(times.max()),
            uncompressed_crc=zlib.crc32(raw),
            uncompressed_size=len(raw),
        )
        chunk_start = fh.tell()
        chunk.write(builder)
        record = builder.end()
        fh.write(record)
        index_start = fh.tell()
        ids = channel_id[first:stop]
        _, seen = np.unique(ids, return_index=True)
        offsets: dict[int, int] = {}
        indexes: list[bytes] = []
        for cid in ids[np.sort(seen)]:
            mine = ids == cid
            entries = np.column_stack([times[mine], start_at[mine]]).astype("<u8").tobytes()
            offsets[int(cid)] = index_start + sum(len(b) for b in indexes)
            head = struct.pack(
                "<BQHI", Opcode.MESSAGE_INDEX, 6 + len(entries), int(cid), len(entries)
            )
            indexes.append(head + entries)
        fh.write(b"".join(indexes))
        chunk_indexes.append(
            ChunkIndex(
                message_start_time=chunk.message_start_time,
                message_end_time=chunk.message_end_time,
                chunk_start_offset=chunk_start,
                chunk_length=len(record),
                message_index_offsets=offsets,
                message_index_length=sum(len(b) for b in indexes),
                compression=compression,
                compressed_size=len(chunk.data),
                uncompressed_size=len(raw),
            )
        )
        prefix, first = b"", stop
    DataEnd(data_section_crc=0).write(builder)
    fh.write(builder.end())

    summary_start = fh.tell()
    ids, seen, counts = np.unique(channel_id, return_index=True, return_counts=True)
    by_first = np.argsort(seen)
    statistics = Statistics(
        message_count=n,
        schema_count=len(schemas),
        channel_count=len(channel_records),
        attachment_count=0,
        metadata_count=len(metadata_indexes),
        chunk_count=len(chunk_indexes),
        message_start_time=int(log_time[0]),
        message_end_time=int(log_time[-1]),
        channel_message_counts={int(ids[k]): int(counts[k]) for k in by_first},
    )
    groups: tuple[tuple[int, list[Any]], ...] = (
        (Opcode.SCHEMA, schemas),
        (Opcode.CHANNEL, channel_records),
        (Opcode.STATISTICS, [statistics]),
        (Opcode.CHUNK_INDEX, chunk_indexes),
        (Opcode.ATTACHMENT_INDEX, []),
        (Opcode.METADATA_INDEX, metadata_indexes),
    )
    summary_offsets = []
    for opcode, records in groups:
        group_start = builder.count
        for item in records:
            item.write(builder)
        summary_offsets.append(
            SummaryOffset(
                group_opcode=opcode,
                group_start=summary_start + group_start,
                group_length=builder.count - group_start,
            )
        )
    offsets_start = summary_start + builder.count
    for item in summary_offsets:
        item.write(builder)
    summary = builder.end()
    crc = zlib.crc32(
        struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offsets_start), zlib.crc32(summary)
    )
    fh.write(summary)
    Footer(summary_start=summary_start, summary_offset_start=offsets_start, summary_crc=crc).write(
        builder
    )
    fh.write(builder.end())
    fh.write(MCAP0_MAGIC)
