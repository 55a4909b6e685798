// Reads MCAP files with the libraries Foxglove itself runs (interop/run.sh):
//   node check.mjs [--layout LAYOUT.json] FILE.mcap...
// For every file: @mcap/core's streaming reader (CRCs checked, chunks
// decompressed by @mcap/support's handlers) reads every record; each channel's
// ros2msg schema is parsed by @foxglove/rosmsg, and every message decoded by
// @foxglove/rosmsg2-serialization's MessageReader, written again by its
// MessageWriter and compared byte for byte with what the file holds.
// foxglove_msgs/msg/ImageAnnotations is held to Foxglove's own definition
// (@foxglove/schemas): every field we write has Foxglove's name and type, and
// every annotation is one Foxglove draws (a known type, finite points, colour
// components in 0..1, a positive thickness). A layout's topics must be
// channels of the decision log. Exits non-zero on the first failure.
import { readFileSync } from "node:fs";
import { McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import { parse } from "@foxglove/rosmsg";
import { MessageReader, MessageWriter } from "@foxglove/rosmsg2-serialization";
import { foxgloveMessageSchemas, generateRosMsgDefinition } from "@foxglove/schemas/internal.js";

function fail(file, what) {
  console.error(`foxglove check: ${file}: ${what}`);
  process.exit(1);
}

// Foxglove's definitions of the annotation types, by their ROS 2 names.
const foxglove = new Map();
for (const schema of Object.values(foxgloveMessageSchemas)) {
  const def = generateRosMsgDefinition(schema, { rosVersion: 2 });
  foxglove.set(def.rosMsgInterfaceName, def.fields);
}

// Each field of our definition `ours` must be Foxglove's field of that name,
// with the same type and arrayness; the fields we leave out are named.
function sameAsFoxglove(file, name, ours, byName) {
  const theirs = foxglove.get(name.replace("/msg/", "/"));
  if (!theirs) fail(file, `${name} is not a Foxglove schema`);
  for (const f of ours.definitions.filter((d) => !d.isConstant)) {
    const t = theirs.find((d) => d.name === f.name);
    if (!t) fail(file, `${name}.${f.name} is not a field of Foxglove's ${name}`);
    const norm = (type) => type.replace("/msg/", "/");
    if (norm(t.type) !== norm(f.type) || Boolean(t.isArray) !== Boolean(f.isArray)) {
      fail(file, `${name}.${f.name}: ours is ${f.type}${f.isArray ? "[]" : ""}, Foxglove's ${t.type}${t.isArray ? "[]" : ""}`);
    }
    if (f.isComplex) {
      const sub = byName.get(norm(f.type));
      if (!sub) fail(file, `${name}.${f.name}: ${f.type} has no definition in the schema`);
      if (norm(f.type).startsWith("foxglove_msgs/")) sameAsFoxglove(file, norm(f.type), sub, byName);
    }
  }
  const missing = theirs.filter((t) => !ours.definitions.some((f) => f.name === t.name)).map((t) => t.name);
  return missing;
}

const unit = (c) => ["r", "g", "b", "a"].every((k) => Number.isFinite(c[k]) && c[k] >= 0 && c[k] <= 1);
function checkAnnotations(file, msg, at) {
  for (const p of msg.points) {
    if (![0, 1, 2, 3, 4].includes(p.type)) fail(file, `${at}: PointsAnnotation.type ${p.type} is unknown`);
    if (p.points.length === 0) fail(file, `${at}: a PointsAnnotation without points`);
    for (const q of p.points) {
      if (!Number.isFinite(q.x) || !Number.isFinite(q.y)) fail(file, `${at}: a point (${q.x}, ${q.y}) is not finite`);
    }
    if (!unit(p.outline_color) || !unit(p.fill_color)) fail(file, `${at}: a colour component outside 0..1`);
    if (!(p.thickness > 0)) fail(file, `${at}: thickness ${p.thickness} draws nothing`);
  }
  for (const c of msg.circles) {
    if (!(c.diameter > 0) || !unit(c.outline_color)) fail(file, `${at}: a circle Foxglove cannot draw`);
  }
}

const args = process.argv.slice(2);
let layout;
if (args[0] === "--layout") {
  layout = args[1];
  args.splice(0, 2);
}
if (args.length === 0) fail("(none)", "usage: node check.mjs [--layout LAYOUT.json] FILE.mcap...");
const decompressHandlers = await loadDecompressHandlers();
const topicsSeen = new Set();
const said = new Set();
for (const file of args) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(new Uint8Array(readFileSync(file)));
  const schemas = new Map();
  const channels = new Map();
  const counts = new Map();
  let annotationsChecked = 0;
  let record;
  for (;;) {
    try {
      record = reader.nextRecord();
    } catch (e) {
      fail(file, `@mcap/core: ${e.message}`);
    }
    if (!record) break;
    if (record.type === "Schema") {
      if (record.encoding !== "ros2msg") fail(file, `schema ${record.name} is ${record.encoding}, not ros2msg`);
      const text = new TextDecoder().decode(record.data);
      let defs;
      try {
        defs = parse(text, { ros2: true });
      } catch (e) {
        fail(file, `@foxglove/rosmsg cannot parse ${record.name}: ${e.message}`);
      }
      schemas.set(record.id, { name: record.name, defs });
      if (record.name === "foxglove_msgs/msg/ImageAnnotations") {
        const byName = new Map(defs.map((d) => [d.name ?? record.name, d]));
        const top = defs[0];
        const missing = sameAsFoxglove(file, record.name, top, byName);
        // The summary section repeats each schema: say it once.
        if (!said.has(record.name)) {
          said.add(record.name);
          console.log(`${file}: ${record.name} matches Foxglove's fields (${missing.length ? `leaves out ${missing.join(", ")}` : "all of them"})`);
        }
      }
    } else if (record.type === "Channel") {
      const schema = schemas.get(record.schemaId);
      if (!schema) fail(file, `channel ${record.topic} names schema ${record.schemaId}, not written before it`);
      if (record.messageEncoding !== "cdr") fail(file, `channel ${record.topic} is ${record.messageEncoding}, not cdr`);
      channels.set(record.id, {
        topic: record.topic,
        schema: schema.name,
        reader: new MessageReader(schema.defs),
        writer: new MessageWriter(schema.defs),
      });
      topicsSeen.add(record.topic);
    } else if (record.type === "Message") {
      const ch = channels.get(record.channelId);
      if (!ch) fail(file, `a message on channel ${record.channelId}, never declared`);
      const at = `${ch.topic} at log time ${record.logTime}`;
      let msg;
      try {
        msg = ch.reader.readMessage(record.data);
      } catch (e) {
        fail(file, `${at}: Foxglove's reader fails: ${e.message}`);
      }
      const again = ch.writer.writeMessage(msg);
      // CDR pads the end of a message to its alignment; a writer may leave it out.
      const same =
        again.length >= record.data.length - 7 &&
        again.length <= record.data.length &&
        again.every((b, i) => b === record.data[i]) &&
        record.data.subarray(again.length).every((b) => b === 0);
      if (!same) fail(file, `${at}: written again by Foxglove's writer, ${again.length} bytes differ from the file's ${record.data.length}`);
      if (ch.schema === "foxglove_msgs/msg/ImageAnnotations") {
        checkAnnotations(file, msg, at);
        annotationsChecked += 1;
      }
      counts.set(ch.topic, (counts.get(ch.topic) ?? 0) + 1);
    }
  }
  if (!reader.done()) fail(file, "the file ends before its footer");
  const total = [...counts.values()].reduce((a, b) => a + b, 0);
  if (total === 0) fail(file, "no messages");
  const per = [...counts.entries()].map(([t, n]) => `${t} ${n}`).join(", ");
  console.log(`${file}: ${total} messages decoded and re-encoded byte for byte by Foxglove's libraries (${per}); ${annotationsChecked} ImageAnnotations drawable`);
}
if (layout) {
  // Every topic a panel names (an image topic, an annotation topic as a key,
  // a message path's topic before its first '.' or '[') must be a channel.
  let parsed;
  try {
    parsed = JSON.parse(readFileSync(layout, "utf8"));
  } catch (e) {
    fail(layout, `not JSON: ${e.message}`);
  }
  const topics = new Set();
  const walk = (v) => {
    if (typeof v === "string" && v.startsWith("/")) topics.add(v.split(/[.[]/)[0]);
    else if (Array.isArray(v)) v.forEach(walk);
    else if (v && typeof v === "object") {
      for (const [k, x] of Object.entries(v)) {
        if (k.startsWith("/")) topics.add(k);
        walk(x);
      }
    }
  };
  walk(parsed.configById);
  if (topics.size === 0) fail(layout, "names no topic");
  for (const t of topics) if (!topicsSeen.has(t)) fail(layout, `topic ${t} is on no channel of the files read`);
  // Every panel the layout tree places has a configuration, and back.
  const placed = new Set();
  const place = (n) => (typeof n === "string" ? placed.add(n) : n && (place(n.first), place(n.second)));
  place(parsed.layout);
  for (const id of placed) if (!(id in parsed.configById)) fail(layout, `panel ${id} is placed but not configured`);
  for (const id of Object.keys(parsed.configById)) if (!placed.has(id)) fail(layout, `panel ${id} is configured but not placed`);
  console.log(`${layout}: ${placed.size} panels; their ${topics.size} topics (${[...topics].join(", ")}) are channels of the files read`);
}
