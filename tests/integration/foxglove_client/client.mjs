// A Foxglove WebSocket client built on @foxglove/ws-protocol (Foxglove's own client library):
// connects to URL, subscribes to every advertised channel, decodes each message (protobuf
// through the advertised FileDescriptorSet, json as JSON) and prints one JSON line per
// decoded message: {"topic", "encoding", "schema", "message"}. Exits 0 after COUNT messages
// of each topic in TOPICS, 1 on timeout or error.
//   node client.mjs ws://127.0.0.1:8765 /foxglove/scene,/zenform/errors 3 20
import pkg from "@foxglove/ws-protocol";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import WebSocket from "ws";

const { FoxgloveClient } = pkg;
const [url, topicsArg, countArg, timeoutArg] = process.argv.slice(2);
const wanted = new Set(topicsArg.split(","));
const count = Number(countArg ?? 3);
const seen = new Map();
const decoders = new Map();

const timer = setTimeout(() => {
  console.error(`timeout: seen ${JSON.stringify(Object.fromEntries(seen))}`);
  process.exit(1);
}, Number(timeoutArg ?? 20) * 1000);

const client = new FoxgloveClient({
  ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL, "foxglove.sdk.v1"]),
});
client.on("error", (e) => { console.error(`error: ${e}`); process.exit(1); });
client.on("advertise", (channels) => {
  for (const ch of channels) {
    let decode;
    if (ch.encoding === "protobuf") {
      const set = descriptor.FileDescriptorSet.decode(Buffer.from(ch.schema, "base64"));
      const type = protobuf.Root.fromDescriptor(set).lookupType(ch.schemaName);
      decode = (data) => type.toObject(type.decode(data), { longs: Number, enums: String, defaults: true });
    } else if (ch.encoding === "json") {
      decode = (data) => JSON.parse(new TextDecoder().decode(data));
    } else {
      continue;
    }
    const sub = client.subscribe(ch.id);
    decoders.set(sub, { ch, decode });
    console.log(JSON.stringify({ advertised: ch.topic, encoding: ch.encoding, schema: ch.schemaName }));
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const d = decoders.get(subscriptionId);
  if (!d) return;
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const message = d.decode(bytes);
  const n = (seen.get(d.ch.topic) ?? 0) + 1;
  seen.set(d.ch.topic, n);
  if (n <= count) {
    console.log(JSON.stringify({ topic: d.ch.topic, encoding: d.ch.encoding, schema: d.ch.schemaName, message }));
  }
  if ([...wanted].every((t) => (seen.get(t) ?? 0) >= count)) {
    clearTimeout(timer);
    client.close();
    process.exit(0);
  }
});
