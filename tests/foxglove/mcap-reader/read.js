// Reads MCAP files with @mcap/core, the reader Foxglove Studio opens files with, and prints
// one JSON object per file on stdout (tests/mcap_js_reader.py):
//   indexed: through the footer, summary (its CRC checked) and chunk indexes, as Foxglove
//            opens a finished file: messages per topic, chunk count, statistics' counts;
//   stream:  every record from the magic on, every chunk's CRC checked, as Foxglove reads
//            a file it cannot seek: messages per topic.
// A file that fails either way gives {"error": "..."} for that reader.
"use strict";
const fs = require("fs");
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const fzstd = require("fzstd");

const decompressHandlers = {
  zstd: (buffer, _size) => fzstd.decompress(buffer),
};

function fileReadable(path) {
  const fd = fs.openSync(path, "r");
  const size = BigInt(fs.fstatSync(fd).size);
  return {
    size: async () => size,
    read: async (offset, length) => {
      const buf = Buffer.alloc(Number(length));
      fs.readSync(fd, buf, 0, Number(length), Number(offset));
      return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
    },
    close: () => fs.closeSync(fd),
  };
}

async function indexed(path) {
  const readable = fileReadable(path);
  try {
    const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
    const topics = {};
    for await (const m of reader.readMessages()) {
      const topic = reader.channelsById.get(m.channelId).topic;
      topics[topic] = (topics[topic] || 0) + 1;
    }
    const stats = reader.statistics;
    return {
      topics,
      chunks: reader.chunkIndexes.length,
      statistics_messages: stats ? Number(stats.messageCount) : null,
      statistics_chunks: stats ? stats.chunkCount : null,
    };
  } finally {
    readable.close();
  }
}

function stream(path) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(new Uint8Array(fs.readFileSync(path)));
  const channels = new Map();
  const topics = {};
  let record;
  while ((record = reader.nextRecord())) {
    if (record.type === "Channel") channels.set(record.id, record.topic);
    if (record.type === "Message") {
      const topic = channels.get(record.channelId);
      topics[topic] = (topics[topic] || 0) + 1;
    }
  }
  return { topics, done: reader.done() };
}

async function attempt(fn) {
  try {
    return await fn();
  } catch (err) {
    return { error: String(err && err.message ? err.message : err) };
  }
}

(async () => {
  for (const path of process.argv.slice(2)) {
    const out = {
      path,
      indexed: await attempt(() => indexed(path)),
      stream: await attempt(() => stream(path)),
    };
    process.stdout.write(JSON.stringify(out) + "\n");
  }
})();
