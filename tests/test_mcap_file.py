"""The chunk-at-a-time MCAP writer writes the bytes of ``mcap``'s own writer, and ``mcap``'s
reader reads every message back, CRCs checked."""

from __future__ import annotations

import io

import numpy as np
import pytest

from rehabplan.export.mcap_file import Channel, Messages, Stream, write_mcap

mcap_reader = pytest.importorskip("mcap.reader")
mcap_writer = pytest.importorskip("mcap.writer")

COMPRESSION = {
    "zstd": mcap_writer.CompressionType.ZSTD,
    "lz4": mcap_writer.CompressionType.LZ4,
    "": mcap_writer.CompressionType.NONE,
}


def _streams(rng: np.random.Generator) -> tuple[list[Channel], list[Stream]]:
    """Three channels: fixed-size messages at every step, messages of varying sizes at the
    same steps, and one message at the first step (equal log times across channels)."""
    n = 400
    t = np.cumsum(rng.integers(1, 5_000_000, size=n))
    channels = [
        Channel(f"/topic{k}", "cdr", f"pkg/msg/T{k}", "ros2msg", f"float64 x{k}\n".encode(), {"k": str(k)})
        for k in range(3)
    ]  # fmt: skip
    varied = [
        rng.integers(0, 256, size=rng.integers(0, 60)).astype(np.uint8).tobytes() for _ in range(n)
    ]
    streams = [
        Stream(2, t[:1], np.zeros(1, dtype=np.int64), Messages.of([b"once"])),
        Stream(0, t, np.arange(n), Messages.rows(rng.integers(0, 256, size=(n, 37)).astype(np.uint8))),
        Stream(1, t, np.arange(n) + 7, Messages.of(varied)),
    ]  # fmt: skip
    return channels, streams


def _reference(
    channels: list[Channel], streams: list[Stream], metadata, compression: str, chunk_size: int
) -> bytes:
    """The same file written message by message with mcap's writer."""
    buf = io.BytesIO()
    writer = mcap_writer.Writer(buf, chunk_size=chunk_size, compression=COMPRESSION[compression])
    writer.start(profile="ros2", library="test")
    for c in channels:
        schema = writer.register_schema(c.schema_name, c.schema_encoding, c.schema)
        writer.register_channel(c.topic, c.message_encoding, schema, c.metadata)
    for name, pairs in metadata.items():
        writer.add_metadata(name, pairs)
    rows = [
        (int(s.log_time_ns[k]), i, k) for i, s in enumerate(streams) for k in range(len(s.messages))
    ]
    for stamp, i, k in sorted(rows):
        s = streams[i]
        writer.add_message(s.channel + 1, stamp, s.messages[k], stamp, int(s.sequence[k]))
    writer.finish()
    return buf.getvalue()


@pytest.mark.parametrize(
    ("compression", "chunk_size"), [("zstd", 4096), ("lz4", 1000), ("", 1 << 20)]
)
def test_the_file_is_the_bytes_of_mcaps_writer(compression: str, chunk_size: int) -> None:
    channels, streams = _streams(np.random.default_rng(1))
    metadata = {"a": {"x": "1", "y": "two"}, "b": {}}
    buf = io.BytesIO()
    write_mcap(
        buf, profile="ros2", library="test", channels=channels, streams=streams,
        metadata=metadata, compression=compression, chunk_size=chunk_size,
    )  # fmt: skip
    assert buf.getvalue() == _reference(channels, streams, metadata, compression, chunk_size)


def test_mcaps_reader_reads_every_message_back_in_log_time_order() -> None:
    channels, streams = _streams(np.random.default_rng(2))
    buf = io.BytesIO()
    write_mcap(
        buf,
        profile="ros2",
        library="test",
        channels=channels,
        streams=streams,
        metadata={},
        chunk_size=2048,
    )
    buf.seek(0)
    reader = mcap_reader.make_reader(buf, validate_crcs=True)
    summary = reader.get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 3
    read = {c.topic: [] for c in channels}
    for _, channel, message in reader.iter_messages(log_time_order=True):
        read[channel.topic].append((message.log_time, message.sequence, message.data))
    for s in streams:
        expected = [
            (int(s.log_time_ns[k]), int(s.sequence[k]), s.messages[k])
            for k in range(len(s.messages))
        ]
        assert read[channels[s.channel].topic] == expected


def test_a_file_without_messages_is_refused() -> None:
    channels, _ = _streams(np.random.default_rng(3))
    empty = Stream(0, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), Messages.of([]))
    with pytest.raises(ValueError, match="messages"):
        write_mcap(
            io.BytesIO(), profile="", library="", channels=channels, streams=[empty], metadata={}
        )
