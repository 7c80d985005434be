// Foxglove's own JavaScript, run by the tests (node ≥ 18, after `npm ci` in this folder):
//   node foxglove.mjs schema NAME  prints the official JSON Schema of foxglove.NAME
//   node foxglove.mjs read FILE    prints what @mcap/core reads from an MCAP file (indexed, CRCs
//                                  checked): channels, messages per topic, foxglove.* payloads
import { open } from "node:fs/promises";
import { createRequire } from "node:module";

import { McapIndexedReader } from "@mcap/core";

const require = createRequire(import.meta.url);

async function read(path) {
  const zstd = require("@foxglove/wasm-zstd");
  await zstd.isLoaded;
  const file = await open(path, "r");
  try {
    const { size } = await file.stat();
    const readable = {
      size: async () => BigInt(size),
      read: async (offset, length) => {
        const buffer = new Uint8Array(Number(length));
        await file.read(buffer, 0, buffer.length, Number(offset));
        return buffer;
      },
    };
    const reader = await McapIndexedReader.Initialize({
      readable,
      decompressHandlers: { zstd: (data, decompressedSize) => zstd.decompress(data, Number(decompressedSize)) },
    });
    const text = new TextDecoder();
    const channels = [...reader.channelsById.values()].map((channel) => {
      const schema = reader.schemasById.get(channel.schemaId);
      return {
        topic: channel.topic,
        messageEncoding: channel.messageEncoding,
        schemaName: schema?.name ?? "",
        schemaEncoding: schema?.encoding ?? "",
        schema: schema?.name.startsWith("foxglove.") ? text.decode(schema.data) : "",
      };
    });
    const foxglove = new Set(channels.filter((c) => c.schemaName.startsWith("foxglove.")).map((c) => c.topic));
    const counts = {};
    const payloads = {};
    for await (const message of reader.readMessages({ validateCrcs: true })) {
      const topic = reader.channelsById.get(message.channelId).topic;
      counts[topic] = (counts[topic] ?? 0) + 1;
      if (foxglove.has(topic)) {
        (payloads[topic] ??= []).push(text.decode(message.data));
      }
    }
    return { channels, counts, payloads };
  } finally {
    await file.close();
  }
}

const [command, argument] = process.argv.slice(2);
if (command === "schema") {
  const schemas = require("@foxglove/schemas/jsonschema");
  if (!(argument in schemas)) {
    throw new Error(`no schema foxglove.${argument}`);
  }
  process.stdout.write(JSON.stringify(schemas[argument]));
} else if (command === "read") {
  process.stdout.write(JSON.stringify(await read(argument)));
} else {
  throw new Error("usage: node foxglove.mjs schema NAME | read FILE.mcap");
}
