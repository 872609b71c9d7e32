// Reads an mm recording the way Foxglove and Lichtblick read MCAP files, with the same
// libraries (@mcap/core's indexed and streamed readers, @mcap/support's zstd, protobufjs from
// the file's embedded FileDescriptorSet), and checks what the viewer computes:
//
//   * the indexed read (summary, chunk indexes, message indexes) and the streamed read (every
//     record from the start) give the same messages in the same order;
//   * every message decodes from its channel's embedded schema;
//   * the time range a viewer shows, the earliest chunk's message_start_time to the latest
//     chunk's message_end_time, is the first and last message's log_time;
//   * every message path that a layout's Plot panels (and the 3D panel's topics) name resolves
//     on every message of its topic, to a number.
//
// Usage: tsx check.ts FILE.mcap [LAYOUT.json ...]. Prints one JSON summary line; exits 1 with
// every failure listed on stderr.

import { McapIndexedReader, McapStreamReader, McapTypes } from "@mcap/core";
import { loadDecompressHandlers, protobufFromBinaryDescriptor } from "@mcap/support";
import { open, readFile } from "node:fs/promises";
import { createHash } from "node:crypto";

type Decoded = Record<string, unknown>;

const failures: string[] = [];
function fail(message: string): void {
  if (failures.length < 50) failures.push(message);
}

const [file, ...layouts] = process.argv.slice(2);
if (!file) {
  console.error("usage: tsx check.ts FILE.mcap [LAYOUT.json ...]");
  process.exit(2);
}

const decompressHandlers = await loadDecompressHandlers();
const handle = await open(file, "r");
const size = BigInt((await handle.stat()).size);
const indexed = await McapIndexedReader.Initialize({
  decompressHandlers,
  readable: {
    size: async () => size,
    read: async (offset: bigint, length: bigint) => {
      const buffer = new Uint8Array(Number(length));
      await handle.read(buffer, 0, buffer.length, Number(offset));
      return buffer;
    },
  },
});

// What a viewer takes as the data's time range.
let rangeStart: bigint | undefined;
let rangeEnd: bigint | undefined;
for (const chunk of indexed.chunkIndexes) {
  if (rangeStart === undefined || chunk.messageStartTime < rangeStart) rangeStart = chunk.messageStartTime;
  if (rangeEnd === undefined || chunk.messageEndTime > rangeEnd) rangeEnd = chunk.messageEndTime;
}

type Seen = { topic: string; logTime: bigint; digest: string };
const digest = (data: Uint8Array) => createHash("sha256").update(data).digest("hex").slice(0, 16);

// Every decoder from the channel's own schema, as the viewer builds it.
const decoders = new Map<number, (data: Uint8Array) => Decoded>();
function decoderFor(channel: McapTypes.Channel, schema: McapTypes.Schema | undefined) {
  let decode = decoders.get(channel.id);
  if (decode) return decode;
  if (!schema || schema.encoding !== "protobuf" || channel.messageEncoding !== "protobuf") {
    throw new Error(`channel ${channel.topic}: not protobuf with an embedded schema`);
  }
  const root = protobufFromBinaryDescriptor(schema.data);
  const type = root.lookupType(schema.name);
  decode = (data: Uint8Array) =>
    type.toObject(type.decode(data), { defaults: true, longs: Number }) as Decoded;
  decoders.set(channel.id, decode);
  return decode;
}

const indexedMessages: Seen[] = [];
const decodedByTopic = new Map<string, Decoded[]>();
for await (const message of indexed.readMessages()) {
  const channel = indexed.channelsById.get(message.channelId)!;
  const schema = indexed.schemasById.get(channel.schemaId);
  indexedMessages.push({ topic: channel.topic, logTime: message.logTime, digest: digest(message.data) });
  try {
    const decoded = decoderFor(channel, schema)(message.data);
    const list = decodedByTopic.get(channel.topic) ?? [];
    list.push(decoded);
    decodedByTopic.set(channel.topic, list);
  } catch (e) {
    fail(`${channel.topic} at ${message.logTime}: does not decode: ${(e as Error).message}`);
  }
}

// The streamed read, record by record from the file's start.
const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(new Uint8Array(await readFile(file)));
const streamChannels = new Map<number, McapTypes.Channel>();
const streamedMessages: Seen[] = [];
let emptyChunks = 0;
for (let record; (record = stream.nextRecord()); ) {
  if (record.type === "Channel") streamChannels.set(record.id, record);
  if (record.type === "Message") {
    const channel = streamChannels.get(record.channelId);
    streamedMessages.push({ topic: channel?.topic ?? "?", logTime: record.logTime, digest: digest(record.data) });
  }
}
for (const chunk of indexed.chunkIndexes) {
  if (chunk.messageIndexOffsets.size === 0) emptyChunks++;
}
if (!stream.done()) fail("the streamed read did not reach the end of the file");

// The indexed reader yields messages in log-time order; so must the file be written.
if (indexedMessages.length !== streamedMessages.length) {
  fail(`indexed read has ${indexedMessages.length} messages, streamed read ${streamedMessages.length}`);
}
for (let i = 0; i < Math.min(indexedMessages.length, streamedMessages.length); i++) {
  const [a, b] = [indexedMessages[i]!, streamedMessages[i]!];
  if (a.topic !== b.topic || a.logTime !== b.logTime || a.digest !== b.digest) {
    fail(`message ${i}: indexed ${a.topic}@${a.logTime}, streamed ${b.topic}@${b.logTime}`);
    break;
  }
}
const first = indexedMessages[0]?.logTime;
const last = indexedMessages.reduce<bigint | undefined>((m, x) => (m === undefined || x.logTime > m ? x.logTime : m), undefined);
if (emptyChunks > 0) fail(`${emptyChunks} chunks hold no messages`);
if (rangeStart !== first || rangeEnd !== last) {
  fail(`viewer time range ${rangeStart}..${rangeEnd}, messages ${first}..${last}`);
}

// Message paths: `/topic.field.field[index]`, the subset of Foxglove's syntax the layouts use.
function resolve(root: unknown, path: string[]): unknown {
  let value: unknown = root;
  for (const step of path) {
    if (value === null || value === undefined) return undefined;
    const index = /^\[(-?\d+)\]$/.exec(step);
    if (index) {
      if (!Array.isArray(value)) return undefined;
      const k = Number(index[1]);
      value = value[k < 0 ? value.length + k : k];
    } else {
      value = (value as Record<string, unknown>)[step];
    }
  }
  return value;
}

function splitPath(messagePath: string): { topic: string; steps: string[] } | undefined {
  // The longest channel topic the path starts with, then `.field` and `[n]` steps.
  const topics = [...decodedByTopic.keys()].sort((a, b) => b.length - a.length);
  const topic = topics.find((t) => messagePath === t || messagePath.startsWith(`${t}.`) || messagePath.startsWith(`${t}[`));
  if (!topic) return undefined;
  const rest = messagePath.slice(topic.length);
  const steps = rest.match(/\.[A-Za-z_][A-Za-z0-9_]*|\[-?\d+\]/g) ?? [];
  if (steps.join("") !== rest) return undefined;
  return { topic, steps: steps.map((s) => (s.startsWith(".") ? s.slice(1) : s)) };
}

let pathsChecked = 0;
let valuesChecked = 0;
for (const layoutFile of layouts) {
  const layout = JSON.parse(await readFile(layoutFile, "utf8"));
  for (const [panel, config] of Object.entries<Record<string, unknown>>(layout.configById ?? {})) {
    if (panel.startsWith("Plot!")) {
      for (const series of (config.paths as { value: string }[]) ?? []) {
        const split = splitPath(series.value);
        if (!split) {
          fail(`${layoutFile} ${panel}: ${series.value} names no topic of the file`);
          continue;
        }
        pathsChecked++;
        const messages = decodedByTopic.get(split.topic) ?? [];
        if (messages.length === 0) fail(`${layoutFile} ${panel}: ${split.topic} has no messages`);
        let bad = 0;
        for (const m of messages) {
          const v = resolve(m, split.steps);
          valuesChecked++;
          if (!(typeof v === "number" || typeof v === "bigint") || (typeof v === "number" && Number.isNaN(v))) bad++;
        }
        if (bad > 0) fail(`${layoutFile} ${panel}: ${series.value} is not a number on ${bad} of ${messages.length} messages`);
      }
    }
    if (panel.startsWith("3D!")) {
      // Where Lichtblick's 3D panel reads them (RendererConfig.scene.transforms).
      const transforms = (config.scene as { transforms?: Record<string, unknown> } | undefined)?.transforms;
      if (transforms?.enablePreloading !== true) fail(`${layoutFile} ${panel}: TF preloading is off`);
      for (const topic of Object.keys((config.topics as Record<string, unknown>) ?? {})) {
        if (!decodedByTopic.has(topic)) fail(`${layoutFile} ${panel}: topic ${topic} is not in the file`);
      }
    }
  }
}
if (layouts.length > 0 && pathsChecked === 0) fail("the layouts name no plot paths");

// Every panel the layout trees place (tabs included) has a config, and every config is placed.
type Mosaic = string | { first: Mosaic; second: Mosaic } | null | undefined;
for (const layoutFile of layouts) {
  const layout = JSON.parse(await readFile(layoutFile, "utf8"));
  const configs = layout.configById ?? {};
  const placed = new Set<string>();
  const walk = (node: Mosaic) => {
    if (!node) return;
    if (typeof node === "string") {
      placed.add(node);
      for (const tab of (configs[node]?.tabs as { layout?: Mosaic }[]) ?? []) walk(tab.layout);
      return;
    }
    walk(node.first);
    walk(node.second);
  };
  walk(layout.layout);
  for (const id of placed) if (!(id in configs)) fail(`${layoutFile}: panel ${id} has no config`);
  for (const id of Object.keys(configs)) if (!placed.has(id)) fail(`${layoutFile}: panel ${id} is not placed`);
}

await handle.close();
console.log(
  JSON.stringify({
    file,
    messages: indexedMessages.length,
    chunks: indexed.chunkIndexes.length,
    range_start_ns: String(rangeStart),
    range_end_ns: String(rangeEnd),
    paths_checked: pathsChecked,
    values_checked: valuesChecked,
    topics: decodedByTopic.size,
  }),
);
if (failures.length > 0) {
  for (const f of failures) console.error(f);
  process.exit(1);
}
