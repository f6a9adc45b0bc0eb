// Validate a .glb or .gltf with the Khronos glTF-Validator; print its JSON report on stdout.
//
//   node scripts/validate_gltf.mjs FILE
//
// The npm package gltf-validator is looked up in .tools/node_modules (where scripts/install.sh
// puts it), then by node's usual resolution.  External buffers and images are read relative to
// FILE.  Exit 0 with a report (whatever it finds), 1 if the file cannot be parsed at all,
// 2 on usage, 3 if gltf-validator is not installed.
import fs from "node:fs";
import path from "node:path";
import { createRequire } from "node:module";

function loadValidator() {
  const tools = new URL("../.tools/", import.meta.url);
  for (const base of [tools, import.meta.url]) {
    try {
      return createRequire(base)("gltf-validator");
    } catch {}
  }
  console.error("gltf-validator is not installed: run scripts/install.sh (npm install into .tools/)");
  process.exit(3);
}

const file = process.argv[2];
if (!file || process.argv.length > 3) {
  console.error("usage: node scripts/validate_gltf.mjs FILE.glb|FILE.gltf");
  process.exit(2);
}
const validator = loadValidator();
const full = path.resolve(file);
let data;
try {
  data = new Uint8Array(fs.readFileSync(full));
} catch (e) {
  console.error(`cannot read ${file}: ${e.message}`);
  process.exit(1);
}
try {
  const report = await validator.validateBytes(data, {
    uri: path.basename(full),
    maxIssues: 0,
    writeTimestamp: false,
    externalResourceFunction: (uri) =>
      fs.promises.readFile(path.resolve(path.dirname(full), decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
  });
  console.log(JSON.stringify(report, null, 1));
} catch (e) {
  console.error(String(e));
  process.exit(1);
}
