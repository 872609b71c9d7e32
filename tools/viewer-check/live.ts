// Connects to mm's live server the way Lichtblick's FoxgloveWebSocketPlayer does: through
// @foxglove/ws-protocol's FoxgloveClient, which offers only `foxglove.websocket.v1`, over a
// standard WebSocket (the `ws` package stands in for the browser's). Run by tests/live.rs.
//
//   tsx live.ts URL TOPIC[,TOPIC…] OUT.json
//
// Subscribes to the topics as soon as they are advertised, decodes every message with protobufjs
// from the schema the server advertised (as the viewer does, through @mcap/support), and stays
// until the server closes the connection at the end of the run. OUT.json holds what the client
// saw: the negotiated subprotocol, serverInfo, every advertised channel, and per subscribed
// topic each message's log time, bytes (base64) and decoded fields, so the test compares them
// with the recording. Exit 1 with a reason on stderr when the client could not follow.

// The package's "main" is CommonJS, whose named exports Node's ESM loader cannot see.
import wsProtocol from "@foxglove/ws-protocol";
import { protobufFromBinaryDescriptor } from "@mcap/support";
import { writeFile } from "node:fs/promises";
import WebSocket from "ws";

const [url, topicList, outFile] = process.argv.slice(2);
if (!url || !topicList || !outFile) {
  console.error("usage: tsx live.ts URL TOPIC[,TOPIC…] OUT.json");
  process.exit(2);
}
const { FoxgloveClient } = wsProtocol;
const wanted = new Set(topicList.split(","));

type Received = { logTime: string; data: string; decoded: unknown };
type Topic = { channelId: number; schemaName: string; messages: Received[] };

const errors: string[] = [];
const advertised: { id: number; topic: string; encoding: string; schemaName: string; schemaEncoding: string }[] = [];
const topics = new Map<string, Topic>();
const bySubscription = new Map<number, { topic: Topic; decode: (data: Uint8Array) => unknown }>();
let serverInfo: unknown = null;

const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws: ws as unknown as ConstructorParameters<typeof FoxgloveClient>[0]["ws"] });

client.on("error", (e) => errors.push(`client error: ${e.message}`));
client.on("serverInfo", (info) => {
  serverInfo = info;
});
client.on("advertise", (channels) => {
  for (const c of channels) {
    advertised.push({
      id: c.id,
      topic: c.topic,
      encoding: c.encoding,
      schemaName: c.schemaName,
      schemaEncoding: c.schemaEncoding ?? "",
    });
    if (!wanted.has(c.topic) || topics.has(c.topic)) continue;
    if (c.encoding !== "protobuf" || c.schemaEncoding !== "protobuf") {
      errors.push(`${c.topic}: advertised as ${c.encoding}/${c.schemaEncoding}, not protobuf`);
      continue;
    }
    // The schema is a base64 FileDescriptorSet, decoded as Lichtblick's player does.
    const root = protobufFromBinaryDescriptor(Buffer.from(c.schema, "base64"));
    const type = root.lookupType(c.schemaName);
    const topic: Topic = { channelId: c.id, schemaName: c.schemaName, messages: [] };
    topics.set(c.topic, topic);
    const subscription = client.subscribe(c.id);
    bySubscription.set(subscription, {
      topic,
      decode: (data) => type.toObject(type.decode(data), { defaults: true, longs: String }),
    });
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const entry = bySubscription.get(subscriptionId);
  if (!entry) {
    errors.push(`a message for subscription ${subscriptionId}, which this client never made`);
    return;
  }
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  let decoded: unknown;
  try {
    decoded = entry.decode(bytes);
  } catch (e) {
    errors.push(`${entry.topic.schemaName} at ${timestamp}: does not decode: ${(e as Error).message}`);
    return;
  }
  entry.topic.messages.push({
    logTime: timestamp.toString(),
    data: Buffer.from(bytes).toString("base64"),
    decoded,
  });
});

const closed = new Promise<void>((resolve) => client.on("close", () => resolve()));
// A run that never ends is a failure, not a hang: the test's runs last seconds.
const timeout = setTimeout(() => {
  errors.push("the server did not close the connection within 120 s");
  client.close();
}, 120_000);
await closed;
clearTimeout(timeout);

await writeFile(
  outFile,
  JSON.stringify({
    subprotocol: ws.protocol,
    serverInfo,
    advertised,
    topics: Object.fromEntries(topics),
    errors,
  }),
);
if (errors.length > 0) {
  console.error(errors.join("\n"));
  process.exit(1);
}
