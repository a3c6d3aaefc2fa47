// Reads an MCAP file with the libraries Foxglove uses (@mcap/core, @mcap/nodejs, @mcap/support)
// and prints JSON per channel: topic, schema name and encoding, message encoding, message count.
// Usage: node check_mcap.mjs FILE.mcap [SAMPLE]  (SAMPLE: the index of one message per channel
// printed whole besides the first, default 100)
//
// Two readers, because a viewer takes one or the other: the indexed reader (summary section,
// chunk indexes) for a finished file, the stream reader (every record in order) for one without
// a usable summary. Each message is decoded as JSON and its fields checked against its schema.
import { open, readFile } from "node:fs/promises";

import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";

const [path, sampleArg = "100"] = process.argv.slice(2);
if (!path) {
  console.error("usage: node check_mcap.mjs FILE.mcap [SAMPLE]");
  process.exit(2);
}

const decompressHandlers = await loadDecompressHandlers();
const text = new TextDecoder();

function schemaProperties(schema) {
  if (!schema || schema.encoding !== "jsonschema") return null;
  const parsed = JSON.parse(text.decode(schema.data));
  return new Set(Object.keys(parsed.properties ?? {}));
}

// Indexed read: what Foxglove does for a complete file.
const fh = await open(path, "r");
const reader = await McapIndexedReader.Initialize({ readable: new FileHandleReadable(fh), decompressHandlers });
const channels = {};
for (const [id, ch] of reader.channelsById) {
  const schema = reader.schemasById.get(ch.schemaId);
  channels[id] = {
    topic: ch.topic,
    messageEncoding: ch.messageEncoding,
    schemaId: ch.schemaId,
    hasSchema: schema !== undefined,
    schemaName: schema?.name ?? null,
    schemaEncoding: schema?.encoding ?? null,
    count: 0,
    // a channel without messages may be left out of the counts; no Statistics record: -1
    statisticsCount: reader.statistics ? Number(reader.statistics.channelMessageCounts.get(id) ?? 0) : -1,
    streamCount: 0,
    undecodable: 0,
    fieldsNotInSchema: [],
    first: null,
    _props: schemaProperties(schema),
  };
}
const sampleIndex = Number(sampleArg);
for await (const msg of reader.readMessages({ validateCrcs: true })) {
  const c = channels[msg.channelId];
  let value;
  try {
    value = JSON.parse(text.decode(msg.data));
  } catch {
    c.undecodable += 1;
    c.count += 1;
    continue;
  }
  if (c.count === 0) c.first = value;
  if (c.count === sampleIndex) c.sample = value;
  if (c._props) {
    for (const k of Object.keys(value)) {
      if (!c._props.has(k) && !c.fieldsNotInSchema.includes(k)) c.fieldsNotInSchema.push(k);
    }
  }
  c.count += 1;
}
const metadata = [];
for await (const m of reader.readMetadata()) metadata.push(m.name);
await fh.close();

// Stream read: every record in file order, CRCs checked.
const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(await readFile(path));
const streamSchemas = new Set();
let streamDone = false;
for (let rec; (rec = stream.nextRecord()); ) {
  if (rec.type === "Schema") streamSchemas.add(rec.id);
  else if (rec.type === "Message" && channels[rec.channelId]) channels[rec.channelId].streamCount += 1;
}
streamDone = stream.done();

const out = {
  profile: reader.header.profile,
  library: reader.header.library,
  streamComplete: streamDone,
  streamSchemaIds: [...streamSchemas].sort((a, b) => a - b),
  metadata,
  channels: Object.values(channels).map(({ _props, ...c }) => c),
};
process.stdout.write(JSON.stringify(out) + "\n");
