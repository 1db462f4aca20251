// A Foxglove WebSocket client driven line by line, for the ilosa viz tests.
//
// Uses the protocol's official client, @foxglove/ws-protocol (FoxgloveClient, typescript/ws-protocol/src/
// FoxgloveClient.ts at foxglove/ws-protocol 0cfdee7e, package 0.8.0), over the `ws` package, and decodes
// protobuf channels with protobufjs from the FileDescriptorSet the server advertises, as the Foxglove app does.
//
// The WebSocket is made as the package's own documentation shows it (typescript/ws-protocol/README.md and
// the ws-protocol-examples' simple-client): new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]), that is
// "foxglove.websocket.v1". ilosa viz's gate (services/foxglove/gate.py) accepts it; the SDK's own server behind the
// gate takes only "foxglove.sdk.v1", which the gate offers it in the client's place.
//
// usage: node client.js ws://127.0.0.1:PORT [--origin ORIGIN] [--host HOST] [--subprotocol NAME]
//   --origin / --host: the Origin and Host headers a browser page would send (tests of the gate);
//   --subprotocol: offer NAME instead of the default.
// stdin: one JSON command a line:
//   {"op": "subscribe", "topics": [...], "max": N}     decoded messages of those topics, at most N each
//   {"op": "call", "service": NAME, "request": {...}}  a service call (json encoding)
//   {"op": "advertise", "topic": T, "schemaName": S}   a client channel (json encoding)
//   {"op": "publish", "topic": T, "json": {...}} | {"op": "publish", "topic": T, "raw": "text"}
//   {"op": "getParameters", "names": [...]}  |  {"op": "setParameters", "parameters": [...]}
//   {"op": "quit"}
// stdout: one JSON event a line: open, serverInfo, advertise, services, message, response, failure,
// parameters, status, advertised, refused, error, close.
"use strict";

const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");
const readline = require("readline");

const url = process.argv[2];
const emit = (obj) => process.stdout.write(JSON.stringify(obj) + "\n");
const option = (name) => {
  const i = process.argv.indexOf(name);
  return i > 2 && i + 1 < process.argv.length ? process.argv[i + 1] : undefined;
};
const wsOptions = {};
if (option("--origin") !== undefined) wsOptions.origin = option("--origin");
if (option("--host") !== undefined) wsOptions.headers = { Host: option("--host") };

const ws = new WebSocket(url, [option("--subprotocol") || FoxgloveClient.SUPPORTED_SUBPROTOCOL], wsOptions);
ws.on("unexpected-response", (_req, res) => {
  emit({ ev: "refused", status: res.statusCode });
  process.exit(0);
});
const client = new FoxgloveClient({ ws });
const channels = new Map(); // id -> channel
const byTopic = new Map(); // topic -> channel
const decoders = new Map(); // channel id -> (bytes) => object
const wanted = new Map(); // topic -> remaining count
const subscriptions = new Map(); // subscription id -> channel
const services = new Map(); // name -> service
const clientChannels = new Map(); // topic -> client channel id
const calls = new Map(); // call id -> service name
let nextCall = 1;
const textDecoder = new TextDecoder();
const textEncoder = new TextEncoder();

function decoderFor(channel) {
  if (channel.encoding === "protobuf") {
    const set = descriptor.FileDescriptorSet.decode(Buffer.from(channel.schema, "base64"));
    const type = protobuf.Root.fromDescriptor(set).lookupType(channel.schemaName);
    return (bytes) => type.toObject(type.decode(bytes), { longs: Number, enums: String, defaults: true });
  }
  if (channel.encoding === "json") {
    return (bytes) => JSON.parse(textDecoder.decode(bytes));
  }
  return (bytes) => ({ bytes: bytes.byteLength });
}

function trySubscribe(topic) {
  const channel = byTopic.get(topic);
  if (!channel || !wanted.has(topic) || wanted.get(topic) <= 0 || channel.subscribed) return;
  channel.subscribed = client.subscribe(channel.id);
  subscriptions.set(channel.subscribed, channel);
}

client.on("open", () => emit({ ev: "open" }));
client.on("error", (err) => emit({ ev: "error", error: String(err && err.message ? err.message : err) }));
client.on("close", () => { emit({ ev: "close" }); process.exit(0); });
client.on("serverInfo", (info) => emit({ ev: "serverInfo", name: info.name, capabilities: info.capabilities,
  supportedEncodings: info.supportedEncodings }));
client.on("advertise", (list) => {
  for (const ch of list) {
    channels.set(ch.id, ch);
    byTopic.set(ch.topic, ch);
    trySubscribe(ch.topic);
  }
  emit({ ev: "advertise", channels: list.map((c) => ({ id: c.id, topic: c.topic, encoding: c.encoding,
    schemaName: c.schemaName })) });
});
client.on("advertiseServices", (list) => {
  for (const s of list) services.set(s.name, s);
  emit({ ev: "services", services: list.map((s) => s.name) });
});
client.on("message", ({ subscriptionId, data }) => {
  const channel = subscriptions.get(subscriptionId);
  if (!channel) return;
  const left = wanted.get(channel.topic) || 0;
  if (left <= 0) return;
  wanted.set(channel.topic, left - 1);
  let msg;
  try {
    if (!decoders.has(channel.id)) decoders.set(channel.id, decoderFor(channel));
    const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
    msg = decoders.get(channel.id)(bytes);
  } catch (err) {
    emit({ ev: "error", topic: channel.topic, error: "decode: " + String(err.message || err) });
    return;
  }
  emit({ ev: "message", topic: channel.topic, schemaName: channel.schemaName, msg });
  if (left - 1 === 0) client.unsubscribe(subscriptionId);
});
client.on("serviceCallResponse", (resp) => {
  const text = textDecoder.decode(new Uint8Array(resp.data.buffer, resp.data.byteOffset, resp.data.byteLength));
  let parsed;
  try { parsed = JSON.parse(text); } catch (_e) { parsed = text; }
  emit({ ev: "response", service: calls.get(resp.callId), callId: resp.callId, data: parsed });
});
client.on("serviceCallFailure", (f) => emit({ ev: "failure", service: calls.get(f.callId), message: f.message }));
client.on("parameterValues", (p) => emit({ ev: "parameters", id: p.id, parameters: p.parameters }));
client.on("status", (s) => emit({ ev: "status", level: s.level, message: s.message }));

const rl = readline.createInterface({ input: process.stdin });
rl.on("line", (line) => {
  let cmd;
  try { cmd = JSON.parse(line); } catch (_e) { emit({ ev: "error", error: "bad command" }); return; }
  if (cmd.op === "subscribe") {
    for (const t of cmd.topics) { wanted.set(t, cmd.max || 1e9); trySubscribe(t); }
  } else if (cmd.op === "call") {
    const s = services.get(cmd.service);
    if (!s) { emit({ ev: "failure", service: cmd.service, message: "not advertised" }); return; }
    const callId = nextCall++;
    calls.set(callId, cmd.service);
    client.sendServiceCallRequest({ serviceId: s.id, callId, encoding: "json",
      data: new DataView(textEncoder.encode(JSON.stringify(cmd.request || {})).buffer) });
  } else if (cmd.op === "advertise") {
    const id = client.advertise({ topic: cmd.topic, encoding: "json", schemaName: cmd.schemaName });
    clientChannels.set(cmd.topic, id);
    emit({ ev: "advertised", topic: cmd.topic, id });
  } else if (cmd.op === "publish") {
    const id = clientChannels.get(cmd.topic);
    const text = cmd.raw !== undefined ? cmd.raw : JSON.stringify(cmd.json);
    client.sendMessage(id, textEncoder.encode(text));
    emit({ ev: "published", topic: cmd.topic });
  } else if (cmd.op === "getParameters") {
    client.getParameters(cmd.names || [], cmd.id || "get");
  } else if (cmd.op === "setParameters") {
    client.setParameters(cmd.parameters, cmd.id || "set");
  } else if (cmd.op === "quit") {
    client.close();
    setTimeout(() => process.exit(0), 200);
  }
});
rl.on("close", () => { client.close(); setTimeout(() => process.exit(0), 200); });
