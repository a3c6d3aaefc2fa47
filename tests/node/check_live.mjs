// Connects to a Foxglove WebSocket server with the protocol's own client (@foxglove/ws-protocol,
// on the `ws` WebSocket), subscribes to every advertised channel and collects messages, then
// prints one JSON line: the negotiated subprotocol, the channels, per-topic counts and messages.
//
// Usage: node check_live.mjs URL [MODE] [MAX_SECONDS]
//   MODE: "v1"   offers only foxglove.websocket.v1 (FoxgloveClient.SUPPORTED_SUBPROTOCOL, what
//                older viewers offer);
//         "sdk"  offers only foxglove.sdk.v1 (what foxglove-sdk servers accept);
//         "both" offers foxglove.sdk.v1 then foxglove.websocket.v1 (what current viewers offer).
// It prints "subscribed" on a line of its own once subscribed, then collects until its stdin
// closes (the test closes it when the loop has finished) or MAX_SECONDS pass.
import wsProtocol from "@foxglove/ws-protocol"; // CommonJS: no named exports
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, mode = "sdk", maxSeconds = "30"] = process.argv.slice(2);
if (!url) {
  console.error("usage: node check_live.mjs URL [v1|sdk|both] [MAX_SECONDS]");
  process.exit(2);
}
const offers = {
  v1: [FoxgloveClient.SUPPORTED_SUBPROTOCOL],
  sdk: ["foxglove.sdk.v1"],
  both: ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL],
}[mode];
if (!offers) {
  console.error(`unknown mode ${mode}`);
  process.exit(2);
}

const KEEP = 400; // decoded messages kept per topic (a 3 s run at 20 Hz sends about 60)
const ws = new WebSocket(url, offers);
const client = new FoxgloveClient({ ws });
const text = new TextDecoder();
const out = { mode, offered: offers, connected: false, subprotocol: null, serverInfo: null, channels: [],
  counts: {}, messages: {}, errors: [] };
const topicOfSub = new Map();
let finished = false;

function finish(code = 0) {
  if (finished) return;
  finished = true;
  process.stdout.write(JSON.stringify(out) + "\n");
  try {
    client.close();
  } catch {}
  // exit after stdout drains; the socket may still be closing
  process.stdout.write("", () => process.exit(code));
}

client.on("open", () => {
  out.connected = true;
  out.subprotocol = ws.protocol;
});
client.on("error", (e) => {
  out.errors.push(String(e?.message ?? e));
  if (!out.connected) finish(3); // the handshake was refused
});
client.on("close", (e) => {
  out.closeCode = e?.code ?? null;
  finish(out.connected ? 0 : 3);
});
client.on("serverInfo", (info) => {
  out.serverInfo = { name: info.name, capabilities: info.capabilities, metadata: info.metadata ?? null };
});
client.on("advertise", (channels) => {
  for (const ch of channels) {
    out.channels.push({ id: ch.id, topic: ch.topic, encoding: ch.encoding, schemaName: ch.schemaName,
      schemaEncoding: ch.schemaEncoding ?? null, schema: ch.schema });
    topicOfSub.set(client.subscribe(ch.id), ch.topic);
    out.counts[ch.topic] = 0;
    out.messages[ch.topic] = [];
  }
  // the server sends all its channels in its first advertise
  process.stdout.write("subscribed\n");
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = topicOfSub.get(subscriptionId);
  out.counts[topic] += 1;
  const kept = out.messages[topic];
  if (kept.length < KEEP) {
    try {
      kept.push({ logTime: String(timestamp), value: JSON.parse(text.decode(data)) });
    } catch (e) {
      out.errors.push(`${topic}: undecodable message (${e.message})`);
    }
  }
});

process.stdin.on("end", () => setTimeout(() => finish(0), 300));
process.stdin.resume();
setTimeout(() => {
  out.errors.push(`timed out after ${maxSeconds} s`);
  finish(out.connected ? 0 : 3);
}, Number(maxSeconds) * 1000);
