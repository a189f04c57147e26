// Decodes every message of every topic of an MCAP log with Foxglove's own
// libraries (not ours): @mcap/core (the indexed reader, which follows the
// summary's chunk indexes, and the stream reader, which walks the file),
// @foxglove/rosmsg for the ros2msg schemas, @foxglove/rosmsg2-serialization
// for CDR and @foxglove/wasm-zstd for the chunks.
//
// usage: node foxglove_decode.mjs LOG.mcap   (NODE_PATH: the installed node_modules)
// Prints JSON: per reader, messages per topic; every message decoded, and the
// first message of each topic (numbers as numbers, bigints as strings).
import { createRequire } from "node:module";
import { open, readFile } from "node:fs/promises";

const require = createRequire(process.env.NODE_PATH.split(":")[0] + "/");
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");
const zstd = require("@foxglove/wasm-zstd");

await zstd.isLoaded;
const decompressHandlers = {
  zstd: (buffer, size) => zstd.decompress(buffer, Number(size)),
};

const path = process.argv[2];
const readers = new Map();
function decoderFor(channel, schema) {
  let r = readers.get(channel.id);
  if (!r) {
    if (channel.messageEncoding !== "cdr" || schema?.encoding !== "ros2msg") {
      throw new Error(`${channel.topic}: encoding ${channel.messageEncoding} / ${schema?.encoding}`);
    }
    const text = new TextDecoder().decode(schema.data);
    r = new MessageReader(parse(text, { ros2: true }));
    readers.set(channel.id, r);
  }
  return r;
}

// Typed arrays (float64[] and int64[] decode to them) as arrays; bigints as strings.
const plain = (v) =>
  JSON.parse(
    JSON.stringify(v, (_, x) => {
      if (typeof x === "bigint") return x.toString();
      if (ArrayBuffer.isView(x)) return Array.from(x, (e) => (typeof e === "bigint" ? e.toString() : e));
      return x;
    }),
  );

// The indexed reader: summary, chunk indexes, message indexes.
const handle = await open(path, "r");
const size = BigInt((await handle.stat()).size);
const readable = {
  size: async () => size,
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    await handle.read(buf, 0, Number(length), Number(offset));
    return buf;
  },
};
const indexed = await McapIndexedReader.Initialize({ readable, decompressHandlers });
const indexedCounts = {};
const first = {};
let lastTime = {};
let outOfOrder = 0;
for await (const m of indexed.readMessages({ validateCrcs: true })) {
  const channel = indexed.channelsById.get(m.channelId);
  const schema = indexed.schemasById.get(channel.schemaId);
  const msg = decoderFor(channel, schema).readMessage(m.data);
  const topic = channel.topic;
  indexedCounts[topic] = (indexedCounts[topic] ?? 0) + 1;
  if (!(topic in first)) first[topic] = plain(msg);
  // The indexed reader yields in log-time order across the overlapping chunks.
  if (lastTime.all !== undefined && m.logTime < lastTime.all) outOfOrder += 1;
  lastTime.all = m.logTime;
}
await handle.close();

// The stream reader: the file front to back, as a live consumer would.
const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(await readFile(path));
const streamCounts = {};
const channels = new Map();
const schemas = new Map();
for (let r; (r = stream.nextRecord()); ) {
  if (r.type === "Schema") schemas.set(r.id, r);
  else if (r.type === "Channel") channels.set(r.id, r);
  else if (r.type === "Message") {
    const channel = channels.get(r.channelId);
    decoderFor(channel, schemas.get(channel.schemaId)).readMessage(r.data);
    streamCounts[channel.topic] = (streamCounts[channel.topic] ?? 0) + 1;
  }
}
if (!stream.done()) throw new Error("the stream reader did not reach the end of the file");

console.log(
  JSON.stringify({
    indexed: indexedCounts,
    stream: streamCounts,
    statistics: Number(indexed.statistics?.messageCount ?? -1),
    chunks: indexed.chunkIndexes.length,
    out_of_order: outOfOrder,
    first,
  }),
);
