"""`ChunkWriter` writes the bytes `mcap`'s own `Writer` writes, for any sequence of the calls the
recorder makes, at every step (what reaches the stream, and when), and what it writes reads
back through `mcap`'s reader with every message where it was put."""

from __future__ import annotations

import io

from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from zenform.logs.chunkwriter import ChunkWriter


class Stream:
    """A stream that keeps every write apart, as `McapLog`'s record file sees them."""

    def __init__(self) -> None:
        self.buf = io.BytesIO()
        self.writes = 0

    def write(self, data) -> int:
        if len(data):
            self.writes += 1
        return self.buf.write(data)

    def tell(self) -> int:
        return self.buf.tell()

    def flush(self) -> None:
        pass


times = st.integers(0, 2**64 - 1)
op = st.one_of(
    st.tuples(st.just("schema"), st.text(max_size=8), st.sampled_from(["msgpack", "jsonschema", ""]),
              st.binary(max_size=40)),
    st.tuples(st.just("channel"), st.text(max_size=12), st.sampled_from(["msgpack", "json", "protobuf"]),
              st.dictionaries(st.text(max_size=4), st.text(max_size=4), max_size=2)),
    st.tuples(st.just("message"), st.integers(0, 40), times, st.binary(max_size=300), times,
              st.integers(0, 2**32 - 1)),
    st.tuples(st.just("message"), st.integers(0, 40), st.integers(10**18, 10**18 + 5000), st.binary(max_size=3000),
              st.integers(0, 2**63), st.integers(0, 2**32 - 1)),
    st.tuples(st.just("metadata"), st.text(max_size=8), st.dictionaries(st.text(max_size=5), st.text(max_size=9),
                                                                        max_size=3)),
    st.tuples(st.just("flush")),
)


def play(ops, chunk_size: int):
    ref_stream, new_stream = Stream(), Stream()
    ref = Writer(ref_stream, chunk_size=chunk_size, compression=CompressionType.ZSTD, enable_data_crcs=True)
    new = ChunkWriter(new_stream, chunk_size=chunk_size)
    ref.start(profile="zenform", library="zenform")
    new.start(profile="zenform", library="zenform")
    schemas, channels = 0, 0
    for o in ops:
        kind = o[0]
        if kind == "schema":
            assert ref.register_schema(*o[1:]) == new.register_schema(*o[1:])
            schemas += 1
        elif kind == "channel":
            topic, encoding, metadata = o[1:]
            sid = len(topic) % (schemas + 1)
            assert ref.register_channel(topic, encoding, sid, metadata) == new.register_channel(topic, encoding, sid,
                                                                                                metadata)
            channels += 1
        elif kind == "message":
            if not channels:
                continue
            cid = o[1] % channels + 1
            _, _, log, data, publish, seq = o
            ref.add_message(cid, log_time=log, data=data, publish_time=publish, sequence=seq)
            new.add_message(cid, log_time=log, data=data, publish_time=publish, sequence=seq)
        elif kind == "metadata":
            ref.add_metadata(o[1], dict(o[2]))
            new.add_metadata(o[1], dict(o[2]))
        else:
            ref.flush()
            new.flush()
        # what is on the stream, step by step: the recorder's crash safety counts on it
        assert new_stream.buf.getvalue() == ref_stream.buf.getvalue(), kind
    ref.finish()
    new.finish()
    return ref_stream, new_stream


@settings(max_examples=300)
@given(st.lists(op, max_size=60), st.sampled_from([64, 300, 4096, 512 * 1024]))
def test_the_bytes_are_those_of_mcaps_writer(ops, chunk_size):
    ref, new = play(ops, chunk_size)
    assert new.buf.getvalue() == ref.buf.getvalue()


def test_a_recorders_traffic_reads_back_in_order_with_its_indexes():
    stream = Stream()
    w = ChunkWriter(stream, chunk_size=4096)
    w.start(profile="zenform", library="zenform")
    sid = w.register_schema("s", "jsonschema", b"{}")
    cids = [w.register_channel(f"zenform/x/robot/{i}/cmd", "msgpack", sid) for i in range(5)]
    sent = []
    for k in range(2000):
        cid = cids[k % 5]
        data = bytes([k % 251]) * (k % 97)
        w.add_message(cid, log_time=10**18 + k, data=data, publish_time=10**18 + k - 1, sequence=k // 5 + 1)
        sent.append((cid, 10**18 + k, data))
        if k == 1000:
            w.add_metadata("m", {"a": "b"})
    w.finish()
    reader = make_reader(io.BytesIO(stream.buf.getvalue()))
    got = [(c.id, m.log_time, m.data) for _, c, m in reader.iter_messages(log_time_order=True)]
    assert got == sent
    summary = reader.get_summary()
    assert summary.statistics.message_count == 2000 and len(summary.chunk_indexes) > 10
    assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
    assert [m.name for m in reader.iter_metadata()] == ["m"]


def test_a_message_whose_field_is_out_of_range_changes_nothing():
    import struct

    import pytest

    def run(bad: bool) -> bytes:
        stream = Stream()
        w = ChunkWriter(stream, chunk_size=4096)
        w.start(profile="p", library="l")
        cid = w.register_channel("t", "msgpack", 0)
        w.add_message(cid, log_time=1, data=b"a", publish_time=1, sequence=1)
        if bad:
            with pytest.raises(struct.error):
                w.add_message(cid, log_time=-1, data=b"b", publish_time=1, sequence=2)
            with pytest.raises(struct.error):
                w.add_message(cid, log_time=2, data=b"b", publish_time=1, sequence=2**32)
        w.add_message(cid, log_time=3, data=b"c", publish_time=3, sequence=2)
        w.finish()
        return stream.buf.getvalue()

    assert run(True) == run(False)
