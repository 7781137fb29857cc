// Receives a rig's live streams from `rigctl serve` with Foxglove's own libraries, the ones
// the Foxglove app is built on: @foxglove/ws-protocol (the WebSocket client),
// @foxglove/rosmsg (the ros2msg schema parser) and @foxglove/rosmsg2-serialization (the CDR
// reader). Every message of every channel is decoded; the output is one JSON object.
//
//   npm install            (in this directory, once)
//   node check_live.mjs ws://127.0.0.1:8765 [SECONDS]
import wsProtocol from "@foxglove/ws-protocol";
import rosmsg from "@foxglove/rosmsg";
import serialization from "@foxglove/rosmsg2-serialization";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const { parse } = rosmsg;
const { MessageReader } = serialization;

const url = process.argv[2] ?? "ws://127.0.0.1:8765";
const seconds = Number(process.argv[3] ?? 5);
// The SDK's server speaks foxglove.sdk.v1, the successor of foxglove.websocket.v1 with the
// same messages; offering both is what the Foxglove app does.
const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const channels = new Map(); // subscription id → {topic, reader, count, errors, last}
let serverName = null;

client.on("serverInfo", (info) => {
  serverName = info.name;
});
client.on("advertise", (advertised) => {
  for (const ch of advertised) {
    let reader = null;
    let error = null;
    try {
      reader = new MessageReader(parse(ch.schema, { ros2: true }));
    } catch (e) {
      error = String(e);
    }
    const id = client.subscribe(ch.id);
    channels.set(id, {
      topic: ch.topic,
      schemaName: ch.schemaName,
      encoding: ch.encoding,
      reader,
      schemaError: error,
      count: 0,
      errors: 0,
      last: null,
    });
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const ch = channels.get(subscriptionId);
  if (!ch) return;
  try {
    ch.last = ch.reader.readMessage(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
    ch.count += 1;
  } catch (e) {
    ch.errors += 1;
  }
});
client.on("error", (e) => {
  console.error(`check_live: ${e}`);
  process.exit(2);
});

const started = Date.now();
setTimeout(() => {
  const elapsed = (Date.now() - started) / 1000;
  const out = { server: serverName, seconds: elapsed, channels: {} };
  for (const ch of channels.values()) {
    const last = ch.last
      ? Object.fromEntries(
          Object.entries(ch.last)
            .slice(0, 4)
            .map(([k, v]) => [k, typeof v === "bigint" ? Number(v) : v]),
        )
      : null;
    out.channels[ch.topic] = {
      schema: ch.schemaName,
      encoding: ch.encoding,
      schema_error: ch.schemaError,
      decoded: ch.count,
      per_s: Math.round(ch.count / elapsed),
      decode_errors: ch.errors,
      last,
    };
  }
  console.log(JSON.stringify(out, null, 2));
  client.close();
  process.exit(0);
}, seconds * 1000);
