// Runs Foxglove's own parseJsonSchema (extracted from the pinned @foxglove/studio-base
// tarball by tests/foxglove_parser.py) on each channel's schema, then decodes each message
// the way its parseChannel does for "json" with a "jsonschema" schema:
// postprocessValue(JSON.parse(text)).
// usage: node parse.js PARSER.js < {topic: {name, schema, messages: [json text]}}
// prints: {topic: {datatypes: {type: [field definitions]}, decoded: [...]} | {error}}
"use strict";
const fs = require("fs");

const source = fs.readFileSync(process.argv[2], "utf8");
// the module's one import: @protobufjs/base64, used only for contentEncoding "base64"
const base64 = {
  length: () => {
    throw new Error("base64 is not expected in these schemas");
  },
  decode: () => {
    throw new Error("base64 is not expected in these schemas");
  },
};
const parseJsonSchema = new Function("base64", `${source}\nreturn parseJsonSchema;`)(base64);

const input = JSON.parse(fs.readFileSync(0, "utf8"));
const out = {};
for (const [topic, channel] of Object.entries(input)) {
  try {
    const { datatypes, postprocessValue } = parseJsonSchema(channel.schema, channel.name);
    const types = {};
    for (const [name, value] of datatypes) {
      types[name] = value.definitions;
    }
    const decoded = channel.messages.map((text) => postprocessValue(JSON.parse(text)));
    out[topic] = { datatypes: types, decoded };
  } catch (err) {
    out[topic] = { error: String((err && err.message) || err) };
  }
}
process.stdout.write(JSON.stringify(out));
