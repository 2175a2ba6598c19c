// Reads MCAP files with Foxglove's TypeScript reader, @mcap/core's McapIndexedReader (the one
// Foxglove's app opens a file with), for tests/integration/test_mcap_readers.py:
//   node read.mjs FILE [FILE ...]
// Per file: opens it through its summary and indexes, checks the summary CRC (Initialize does),
// the data section CRC (the DataEnd record's) and every chunk's CRC (each chunk read by its
// ChunkIndex, decompressed, CRC32 of its records against the Chunk record's), reads every
// message (readMessages, by the message indexes, CRCs validated) and every metadata record,
// and prints one JSON line: counts per topic, channels, schemas, chunks, statistics.
// Any failure: one line on stderr naming the file, exit 1.
import { open } from "node:fs/promises";
import { crc32 } from "@foxglove/crc";
import { McapIndexedReader } from "@mcap/core";
import decompressLz4 from "@foxglove/wasm-lz4";
import * as zstd from "@foxglove/wasm-zstd";

await Promise.all([zstd.isLoaded, decompressLz4.isLoaded]);
const decompressHandlers = {
  zstd: (data, size) => zstd.decompress(data, Number(size)),
  lz4: (data, size) => decompressLz4(data, Number(size)),
};

function readable(handle, size) {
  return {
    size: async () => size,
    read: async (offset, length) => {
      const buf = new Uint8Array(Number(length));
      const { bytesRead } = await handle.read(buf, 0, buf.length, Number(offset));
      if (bytesRead !== buf.length) throw new Error(`short read at ${offset}`);
      return buf;
    },
  };
}

// A Chunk record (spec: opcode 0x06, length, message start/end time, uncompressed size,
// uncompressed CRC, compression string, records): its CRC checked against its decompressed records.
function checkChunk(bytes) {
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  if (bytes[0] !== 0x06) throw new Error(`chunk index points at opcode ${bytes[0]}, not a Chunk`);
  let at = 9 + 16;
  const uncompressedSize = view.getBigUint64(at, true); at += 8;
  const crc = view.getUint32(at, true); at += 4;
  const nameLength = view.getUint32(at, true); at += 4;
  const compression = new TextDecoder().decode(bytes.subarray(at, at + nameLength)); at += nameLength;
  const recordsLength = Number(view.getBigUint64(at, true)); at += 8;
  const records = bytes.subarray(at, at + recordsLength);
  const data = compression === "" ? records : decompressHandlers[compression](records, uncompressedSize);
  if (BigInt(data.length) !== uncompressedSize) throw new Error(`chunk decompressed to ${data.length} bytes, not ${uncompressedSize}`);
  if (crc === 0) return false;
  const actual = crc32(data);
  if (actual !== crc) throw new Error(`chunk CRC ${actual} (expected ${crc})`);
  return true;
}

async function readFile(path) {
  const handle = await open(path, "r");
  try {
    const size = BigInt((await handle.stat()).size);
    const source = readable(handle, size);
    const reader = await McapIndexedReader.Initialize({ readable: source, decompressHandlers });
    let dataCrcChecked = false;
    if (reader.dataSectionCrc !== undefined) {
      const actual = crc32(await source.read(0n, reader.dataEndOffset));
      if (actual !== reader.dataSectionCrc) throw new Error(`data section CRC ${actual} (expected ${reader.dataSectionCrc})`);
      dataCrcChecked = true;
    }
    let chunkCrcsChecked = 0;
    for (const index of reader.chunkIndexes) {
      if (checkChunk(await source.read(index.chunkStartOffset, index.chunkLength))) chunkCrcsChecked++;
    }
    const topics = {};
    const channelMessages = {};
    let messages = 0;
    let last = -1n;
    for await (const message of reader.readMessages({ validateCrcs: true })) {
      if (message.logTime < last) throw new Error(`messages out of log-time order at ${message.logTime}`);
      last = message.logTime;
      const channel = reader.channelsById.get(message.channelId);
      if (channel === undefined) throw new Error(`message on unknown channel ${message.channelId}`);
      topics[channel.topic] = (topics[channel.topic] ?? 0) + 1;
      channelMessages[message.channelId] = (channelMessages[message.channelId] ?? 0) + 1;
      messages++;
    }
    let metadata = 0;
    for await (const _ of reader.readMetadata()) metadata++;
    const stats = reader.statistics;
    return {
      file: path,
      profile: reader.header.profile,
      library: reader.header.library,
      messages,
      topics,
      channel_messages: channelMessages,
      channels: reader.channelsById.size,
      schemas: reader.schemasById.size,
      chunks: reader.chunkIndexes.length,
      metadata,
      data_crc_checked: dataCrcChecked,
      chunk_crcs_checked: chunkCrcsChecked,
      statistics: stats === undefined ? null : {
        message_count: Number(stats.messageCount),
        schema_count: stats.schemaCount,
        channel_count: stats.channelCount,
        chunk_count: stats.chunkCount,
        metadata_count: stats.metadataCount,
        attachment_count: stats.attachmentCount,
        message_start_time: stats.messageStartTime.toString(),
        message_end_time: stats.messageEndTime.toString(),
        channel_message_counts: Object.fromEntries([...stats.channelMessageCounts].map(([k, v]) => [k, Number(v)])),
      },
    };
  } finally {
    await handle.close();
  }
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error("usage: node read.mjs FILE [FILE ...]");
  process.exit(2);
}
for (const path of files) {
  try {
    console.log(JSON.stringify(await readFile(path)));
  } catch (err) {
    console.error(`${path}: ${err?.message ?? err}`);
    process.exit(1);
  }
}
