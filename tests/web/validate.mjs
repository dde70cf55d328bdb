// Runs the Khronos glTF-Validator on each file named and prints one JSON line a file:
//   {"file", "errors", "warnings", "infos", "hints",
//    "codes": {"errors": {CODE: n}, "warnings": {…}, "infos": {…}, "hints": {…}}}
// A `.gltf` reads its side-car buffers and images from beside it. Exits 2 when a file
// cannot be read or the validator cannot parse it at all (that is not a report).
//
//   node tests/web/validate.mjs OUT.glb IN.gltf …

import { readFile } from 'node:fs/promises';
import path from 'node:path';
import { createRequire } from 'node:module';

const require = createRequire(import.meta.url);
const validator = require('gltf-validator');

const SEVERITIES = ['errors', 'warnings', 'infos', 'hints'];

async function validate(file) {
  const bytes = new Uint8Array(await readFile(file));
  const dir = path.dirname(path.resolve(file));
  const report = await validator.validateBytes(bytes, {
    uri: path.basename(file),
    maxIssues: 0,
    writeTimestamp: false,
    externalResourceFunction: async (uri) =>
      new Uint8Array(await readFile(path.resolve(dir, decodeURIComponent(uri)))),
  });
  const codes = Object.fromEntries(SEVERITIES.map((s) => [s, {}]));
  for (const m of report.issues.messages) {
    const bucket = codes[SEVERITIES[m.severity]];
    bucket[m.code] = (bucket[m.code] ?? 0) + 1;
  }
  return {
    file,
    errors: report.issues.numErrors,
    warnings: report.issues.numWarnings,
    infos: report.issues.numInfos,
    hints: report.issues.numHints,
    codes,
  };
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error('usage: node validate.mjs FILE.(glb|gltf)...');
  process.exit(64);
}
let failed = false;
for (const file of files) {
  try {
    console.log(JSON.stringify(await validate(file)));
  } catch (e) {
    console.error(`${file}: the validator could not read it: ${e?.message ?? e}`);
    failed = true;
  }
}
process.exit(failed ? 2 : 0);
