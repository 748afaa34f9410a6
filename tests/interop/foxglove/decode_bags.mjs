#!/usr/bin/env node
// The bag interop check from Foxglove's side: Foxglove's own TypeScript stack reads the project's
// MCAP bags, as the Foxglove app does.
//
//   node tests/interop/foxglove/decode_bags.mjs BAG.mcap...
//       Reads each BAG with @mcap/core (McapIndexedReader over the summary and chunk indexes,
//       chunk CRCs checked; a second pass with McapStreamReader, record by record, must see the
//       same messages per channel as the index and the Statistics record), parses each channel's
//       schema (encoding ros2msg) with @foxglove/rosmsg (`parse(text, {ros2: true})`) and decodes
//       every message with @foxglove/rosmsg2-serialization's MessageReader (CDR). Zstd and LZ4
//       chunks are decompressed with Foxglove's @foxglove/wasm-zstd and @foxglove/wasm-lz4.
//       Checks per message what the definitions make checkable: no bytes left over after the
//       decode (beyond CDR's final padding to 4 bytes), header stamps with nanosec < 1e9, finite
//       unit-quaternion poses and symmetric covariances with a non-negative diagonal
//       (PoseStamped, PoseWithCovarianceStamped, TFMessage), and for the estimator's own types
//       (msgs/tensegrity_denkf_msgs/msg/*.msg) the array lengths (EnsembleState: mean S,
//       covariance S*S, members E*S), finite values and VirtualForce's contact flag against its
//       score and threshold; their schemas in the bag must have the fields of those .msg files.
//       Non-finite sensor values (IMU, pressures, wrench) are counted, not failed: the faults
//       bag has NaN IMU readings on purpose.
//       Prints one JSON object on stdout: {"ok", "versions", "bags": {BAG: {profile, library,
//       compression, messages, errors, topics: {TOPIC: {schema, count, decoded, statistics,
//       streamed, non_finite, error_count, errors (the first few)}}}}}. Exits 1 when any message
//       failed to decode or a check, a bag could not be read or had no messages; 2 on bad usage.
//
// tests/bag_interop.rs runs it (foxglove_typescript_decodes_every_message_of_the_shipped_bags_
// and_a_replay). It needs node_modules/ from package-lock.json: scripts/setup-foxglove.sh.
import { readFileSync } from "node:fs";
import { readFile } from "node:fs/promises";
import path from "node:path";
import { fileURLToPath } from "node:url";

import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import lz4 from "@foxglove/wasm-lz4";
import zstd from "@foxglove/wasm-zstd";

const HERE = path.dirname(fileURLToPath(import.meta.url));
const MSG_DIR = path.resolve(HERE, "../../../msgs/tensegrity_denkf_msgs/msg");
const PACKAGES = [
  "@mcap/core",
  "@foxglove/rosmsg",
  "@foxglove/rosmsg2-serialization",
  "@foxglove/wasm-zstd",
  "@foxglove/wasm-lz4",
];
// Errors kept per topic (all are counted).
const MAX_ERRORS = 5;
// |norm - 1| allowed for a unit quaternion.
const QUAT_TOL = 1e-6;

function versions() {
  const out = {};
  for (const name of PACKAGES) {
    const file = path.join(HERE, "node_modules", name, "package.json");
    out[name] = JSON.parse(readFileSync(file, "utf8")).version;
  }
  return out;
}

async function decompressHandlers() {
  await zstd.isLoaded;
  await lz4.isLoaded;
  return {
    zstd: (buffer, size) => zstd.decompress(buffer, Number(size)),
    lz4: (buffer, size) => lz4(buffer, Number(size)),
  };
}

// --- checks: each returns a list of problems (strings) ---

const isNum = (x) => typeof x === "number" && Number.isFinite(x);
const allFinite = (xs) => Array.from(xs).every(isNum);

function checkStamp(header, where = "header") {
  const problems = [];
  if (typeof header?.frame_id !== "string") problems.push(`${where}.frame_id is not a string`);
  const { sec, nanosec } = header?.stamp ?? {};
  if (!Number.isInteger(sec)) problems.push(`${where}.stamp.sec ${sec} is not an integer`);
  if (!Number.isInteger(nanosec) || nanosec < 0 || nanosec >= 1e9) {
    problems.push(`${where}.stamp.nanosec ${nanosec} is not in [0, 1e9)`);
  }
  return problems;
}

function checkQuaternion(q, where) {
  const values = [q?.x, q?.y, q?.z, q?.w];
  if (!values.every(isNum)) return [`${where} is not finite: ${values}`];
  const norm = Math.hypot(...values);
  return Math.abs(norm - 1) > QUAT_TOL ? [`${where} has norm ${norm}, not 1`] : [];
}

function checkPose(pose, where) {
  const p = [pose?.position?.x, pose?.position?.y, pose?.position?.z];
  const problems = p.every(isNum) ? [] : [`${where}.position is not finite: ${p}`];
  return problems.concat(checkQuaternion(pose?.orientation, `${where}.orientation`));
}

// A row-major n x n covariance: finite, symmetric, diagonal >= 0.
function checkCovariance(cov, n, where) {
  if (cov?.length !== n * n) return [`${where} has ${cov?.length} values, expected ${n * n}`];
  if (!allFinite(cov)) return [`${where} is not finite`];
  for (let i = 0; i < n; i++) {
    if (cov[i * n + i] < 0) return [`${where}[${i},${i}] = ${cov[i * n + i]} < 0`];
    for (let j = 0; j < i; j++) {
      const a = cov[i * n + j];
      const b = cov[j * n + i];
      if (Math.abs(a - b) > 1e-9 * Math.max(1, Math.abs(a), Math.abs(b))) {
        return [`${where} is not symmetric: [${i},${j}] = ${a}, [${j},${i}] = ${b}`];
      }
    }
  }
  return [];
}

function checkEnsemble(m) {
  const E = m.ensemble_size;
  const S = m.state_dim;
  const problems = checkStamp(m.header);
  if (!(E > 0 && S > 0)) return problems.concat([`ensemble_size ${E}, state_dim ${S}`]);
  if (m.members.length !== E * S) {
    problems.push(`members has ${m.members.length} values, ensemble_size * state_dim = ${E * S}`);
  }
  if (m.mean.length !== S) problems.push(`mean has ${m.mean.length} values, state_dim ${S}`);
  if (!(isNum(m.rate_hz) && m.rate_hz > 0)) problems.push(`rate_hz ${m.rate_hz}`);
  if (typeof m.used_observation !== "boolean") problems.push("used_observation is not a bool");
  if (!allFinite(m.mean) || !allFinite(m.members)) problems.push("mean or members not finite");
  problems.push(...checkCovariance(m.covariance, S, "covariance"));
  if (problems.length === 0 && S >= 7) {
    const [qx, qy, qz, qw] = Array.from(m.mean.slice(3, 7));
    problems.push(...checkQuaternion({ x: qx, y: qy, z: qz, w: qw }, "mean[3..7]"));
    // The mean position is the members' average (member i at [i*S, (i+1)*S)).
    for (let k = 0; k < 3; k++) {
      let sum = 0;
      for (let i = 0; i < E; i++) sum += m.members[i * S + k];
      if (Math.abs(sum / E - m.mean[k]) > 1e-9 * Math.max(1, Math.abs(m.mean[k]))) {
        problems.push(`mean[${k}] = ${m.mean[k]} but the members average ${sum / E}`);
      }
    }
  }
  return problems;
}

function checkVirtualForce(m) {
  const problems = checkStamp(m.header);
  if (!(isNum(m.delta) && m.delta >= 0)) problems.push(`delta ${m.delta}`);
  if (!(isNum(m.p) && m.p > 0)) problems.push(`p ${m.p}`);
  if (!(isNum(m.position_scale) && m.position_scale > 0)) {
    problems.push(`position_scale ${m.position_scale}`);
  }
  if (m.residual.length < 7 || !allFinite(m.residual)) {
    problems.push(`residual (${m.residual.length} values) is not 7+ finite values`);
  }
  if (!(isNum(m.contact_score) && m.contact_score >= 0)) {
    problems.push(`contact_score ${m.contact_score}`);
  }
  if (!isNum(m.contact_threshold)) problems.push(`contact_threshold ${m.contact_threshold}`);
  if (m.contact !== m.contact_score > m.contact_threshold) {
    problems.push(
      `contact ${m.contact} but contact_score ${m.contact_score}, ` +
        `contact_threshold ${m.contact_threshold}`,
    );
  }
  return problems;
}

function checkTf(m) {
  if (!(m.transforms?.length > 0)) return ["no transforms"];
  const problems = [];
  m.transforms.forEach((t, i) => {
    const where = `transforms[${i}]`;
    problems.push(...checkStamp(t.header, `${where}.header`));
    if (!t.header?.frame_id || !t.child_frame_id) problems.push(`${where}: empty frame id`);
    const v = t.transform?.translation;
    if (![v?.x, v?.y, v?.z].every(isNum)) problems.push(`${where}.translation is not finite`);
    problems.push(...checkQuaternion(t.transform?.rotation, `${where}.rotation`));
  });
  return problems;
}

// Numbers anywhere in a decoded value, for the non-finite count of sensor messages.
function* numbers(value) {
  if (typeof value === "number") yield value;
  else if (ArrayBuffer.isView(value) || Array.isArray(value)) {
    for (const v of value) yield* numbers(v);
  } else if (value && typeof value === "object") {
    for (const v of Object.values(value)) yield* numbers(v);
  }
}

// Sensor inputs: the structure is checked; non-finite values are counted (faults bag), not failed.
function sensorCheck(fixedArrays) {
  return (m, stats) => {
    const problems = checkStamp(m.header);
    for (const [field, n] of fixedArrays) {
      if (m[field]?.length !== n) {
        problems.push(`${field} has ${m[field]?.length} values, not ${n}`);
      }
    }
    if (![...numbers(m)].every(Number.isFinite)) stats.non_finite += 1;
    return problems;
  };
}

const CHECKS = {
  "geometry_msgs/msg/PoseStamped": (m) => checkStamp(m.header).concat(checkPose(m.pose, "pose")),
  "geometry_msgs/msg/PoseWithCovarianceStamped": (m) =>
    checkStamp(m.header)
      .concat(checkPose(m.pose?.pose, "pose.pose"))
      .concat(checkCovariance(m.pose?.covariance, 6, "pose.covariance")),
  "tensegrity_denkf_msgs/msg/EnsembleState": checkEnsemble,
  "tensegrity_denkf_msgs/msg/VirtualForce": checkVirtualForce,
  "tf2_msgs/msg/TFMessage": checkTf,
  "sensor_msgs/msg/Imu": sensorCheck([
    ["orientation_covariance", 9],
    ["angular_velocity_covariance", 9],
    ["linear_acceleration_covariance", 9],
  ]),
  "tensegrity_denkf_msgs/msg/PressureCommand": sensorCheck([]),
  "geometry_msgs/msg/WrenchStamped": sensorCheck([]),
};

// The estimator's own message types: the bag's schema must have the fields of msgs/.
function checkOwnSchema(schemaName, text) {
  const match = /^tensegrity_denkf_msgs\/msg\/(\w+)$/.exec(schemaName);
  if (!match) return [];
  let source;
  try {
    source = readFileSync(path.join(MSG_DIR, `${match[1]}.msg`), "utf8");
  } catch {
    return [`${schemaName}: no ${match[1]}.msg in msgs/tensegrity_denkf_msgs/msg`];
  }
  const fields = (defs) =>
    JSON.stringify(
      defs[0].definitions.map((f) => [f.name, f.type, !!f.isArray, f.arrayLength ?? null]),
    );
  const want = fields(parse(source, { ros2: true, skipTypeFixup: true }));
  const got = fields(parse(text, { ros2: true, skipTypeFixup: true }));
  if (want === got) return [];
  return [`${schemaName}: the bag's schema has fields ${got}, msgs/ has ${want}`];
}

function noteError(stats, text) {
  stats.error_count += 1;
  if (stats.errors.length < MAX_ERRORS) stats.errors.push(text);
}

async function readBag(file, handlers) {
  const report = { profile: null, library: null, compression: [], messages: 0, errors: [] };
  const topics = {};
  report.topics = topics;
  const bytes = await readFile(file);
  const readable = {
    size: async () => BigInt(bytes.byteLength),
    read: async (offset, size) => bytes.subarray(Number(offset), Number(offset + size)),
  };
  let reader;
  try {
    reader = await McapIndexedReader.Initialize({ readable, decompressHandlers: handlers });
  } catch (e) {
    report.errors.push(`McapIndexedReader: ${e.message}`);
    return report;
  }
  report.profile = reader.header.profile;
  report.library = reader.header.library;
  report.compression = [...new Set(reader.chunkIndexes.map((c) => c.compression || "none"))];
  if (report.profile !== "ros2") report.errors.push(`profile '${report.profile}', not ros2`);

  // Per channel: its schema parsed and a MessageReader, or why not.
  const channels = new Map();
  for (const [id, channel] of reader.channelsById) {
    const schema = reader.schemasById.get(channel.schemaId);
    const stats = {
      schema: schema?.name ?? null,
      schema_encoding: schema?.encoding ?? null,
      message_encoding: channel.messageEncoding,
      count: 0,
      decoded: 0,
      statistics: Number(reader.statistics?.channelMessageCounts.get(id) ?? 0n),
      streamed: 0,
      non_finite: 0,
      error_count: 0,
      errors: [],
    };
    topics[channel.topic] = stats;
    const entry = { stats, messageReader: null, check: CHECKS[stats.schema] };
    channels.set(id, entry);
    if (schema?.encoding !== "ros2msg" || channel.messageEncoding !== "cdr") {
      noteError(
        stats,
        `schema encoding ${schema?.encoding}, message encoding ${channel.messageEncoding}`,
      );
      continue;
    }
    try {
      const text = new TextDecoder("utf-8", { fatal: true }).decode(schema.data);
      checkOwnSchema(schema.name, text).forEach((p) => noteError(stats, p));
      entry.messageReader = new MessageReader(parse(text, { ros2: true }));
    } catch (e) {
      noteError(stats, `schema ${schema.name}: ${e.message}`);
    }
  }

  try {
    for await (const message of reader.readMessages({ validateCrcs: true })) {
      report.messages += 1;
      const entry = channels.get(message.channelId);
      if (!entry) {
        report.errors.push(`message on unknown channel ${message.channelId}`);
        continue;
      }
      const { stats, messageReader, check } = entry;
      stats.count += 1;
      if (!messageReader) continue;
      const where = `message ${stats.count - 1} (log time ${message.logTime})`;
      let decoded;
      try {
        decoded = messageReader.readMessage(message.data);
      } catch (e) {
        noteError(stats, `${where}: ${e.message}`);
        continue;
      }
      stats.decoded += 1;
      const left = message.data.byteLength - messageReader.lastReadByteLength();
      // CDR pads the payload to a multiple of 4: more left over means the schema does not cover it.
      if (left > 3 || (left > 0 && message.data.byteLength % 4 !== 0)) {
        noteError(
          stats,
          `${where}: ${left} of ${message.data.byteLength} bytes left after decoding`,
        );
      }
      for (const problem of check ? check(decoded, stats) : []) {
        noteError(stats, `${where}: ${problem}`);
      }
    }
  } catch (e) {
    report.errors.push(`McapIndexedReader.readMessages: ${e.message}`);
  }

  // The same file record by record: every record parsed (chunk CRCs checked) to the footer.
  try {
    const stream = new McapStreamReader({ decompressHandlers: handlers, validateCrcs: true });
    stream.append(bytes);
    for (let record; (record = stream.nextRecord()); ) {
      if (record.type === "Message") {
        const topic = reader.channelsById.get(record.channelId)?.topic;
        if (topic in topics) topics[topic].streamed += 1;
      }
    }
    if (!stream.done()) report.errors.push("McapStreamReader: the file ends before its footer");
  } catch (e) {
    report.errors.push(`McapStreamReader: ${e.message}`);
  }

  if (report.messages === 0) report.errors.push("no messages");
  for (const [topic, s] of Object.entries(topics)) {
    if (s.count !== s.statistics || s.count !== s.streamed) {
      report.errors.push(
        `${topic}: ${s.count} messages through the index, ${s.streamed} streamed, ` +
          `${s.statistics} in the Statistics record`,
      );
    }
  }
  return report;
}

async function main(files) {
  if (files.length === 0 || files.some((f) => f.startsWith("-"))) {
    process.stderr.write("usage: node decode_bags.mjs BAG.mcap...\n");
    return 2;
  }
  const handlers = await decompressHandlers();
  const result = { ok: true, versions: versions(), bags: {} };
  for (const file of files) {
    let report;
    try {
      report = await readBag(file, handlers);
    } catch (e) {
      report = { errors: [e.message], topics: {} };
    }
    result.bags[file] = report;
    const bad = Object.values(report.topics).some(
      (s) => s.error_count > 0 || s.decoded !== s.count,
    );
    if (report.errors.length > 0 || bad) result.ok = false;
  }
  process.stdout.write(JSON.stringify(result, null, 1) + "\n");
  if (!result.ok) {
    for (const [file, report] of Object.entries(result.bags)) {
      for (const e of report.errors) process.stderr.write(`${file}: ${e}\n`);
      for (const [topic, s] of Object.entries(report.topics)) {
        for (const e of s.errors) process.stderr.write(`${file} ${topic}: ${e}\n`);
      }
    }
  }
  return result.ok ? 0 : 1;
}

process.exitCode = await main(process.argv.slice(2));
