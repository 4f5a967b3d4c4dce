// Runs the Khronos glTF-Validator (npm `gltf-validator`) on each file given
// on the command line and prints one JSON line per file:
// {"file", "errors", "warnings", "infos", "hints", "messages": [...]}.
// Exit status 0 when it ran (the caller judges the counts), 1 on failure.
import fs from 'node:fs';
import path from 'node:path';
import validator from 'gltf-validator';

async function validate(file) {
  const data = new Uint8Array(fs.readFileSync(file));
  const dir = path.dirname(file);
  const report = await validator.validateBytes(data, {
    uri: path.basename(file),
    maxIssues: 200,
    externalResourceFunction: (uri) =>
      new Promise((resolve, reject) => {
        fs.readFile(path.join(dir, decodeURIComponent(uri)), (err, d) =>
          err ? reject(err.toString()) : resolve(new Uint8Array(d)));
      }),
  });
  const issues = report.issues;
  return {
    file,
    errors: issues.numErrors,
    warnings: issues.numWarnings,
    infos: issues.numInfos,
    hints: issues.numHints,
    messages: issues.messages.map((m) => ({
      code: m.code, severity: m.severity, pointer: m.pointer ?? null, message: m.message,
    })),
  };
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error('usage: node tests/validate_gltf.mjs FILE.glb ...');
  process.exit(1);
}
try {
  for (const f of files) {
    console.log(JSON.stringify(await validate(f)));
  }
} catch (e) {
  console.error(`validation failed: ${e}`);
  process.exit(1);
}
