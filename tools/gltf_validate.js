#!/usr/bin/env node
// Validate one glTF/GLB file with the Khronos glTF validator (npm package "gltf-validator").
// Usage: node tools/gltf_validate.js FILE
// Prints the validation report as JSON on stdout; exit 0 if it has no errors, 1 if it has
// errors, 2 if the file could not be read or validated at all.
// The package is looked up normally, then in .cache/npm beside this repository's tools folder
// (where `npm install --prefix .cache/npm gltf-validator` puts it), or in $GLTF_VALIDATOR_PREFIX.
"use strict";

const fs = require("fs");
const path = require("path");

function loadValidator() {
  const prefixes = [
    process.env.GLTF_VALIDATOR_PREFIX,
    path.join(__dirname, "..", ".cache", "npm"),
  ].filter(Boolean);
  try {
    return require("gltf-validator");
  } catch (_) {
    for (const prefix of prefixes) {
      try {
        return require(path.join(prefix, "node_modules", "gltf-validator"));
      } catch (_) {
        // try the next location
      }
    }
  }
  console.error("gltf-validator is not installed (npm install --prefix .cache/npm gltf-validator)");
  process.exit(3);
}

async function main() {
  const file = process.argv[2];
  if (!file) {
    console.error("usage: gltf_validate.js FILE");
    process.exit(2);
  }
  const validator = loadValidator();
  const fullPath = path.resolve(file);
  const bytes = new Uint8Array(fs.readFileSync(fullPath));
  const report = await validator.validateBytes(bytes, {
    uri: path.basename(fullPath),
    maxIssues: 200,
    externalResourceFunction: (uri) =>
      fs.promises.readFile(path.resolve(path.dirname(fullPath), decodeURIComponent(uri)))
        .then((data) => new Uint8Array(data)),
  });
  console.log(JSON.stringify(report, null, 2));
  process.exit(report.issues.numErrors > 0 ? 1 : 0);
}

main().catch((err) => {
  console.error(`validation failed: ${err}`);
  process.exit(2);
});
