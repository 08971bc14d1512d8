// Validates glTF/GLB files with the Khronos validator and prints one JSON line per file:
// {"file", "errors", "warnings", "messages": [errors only]}. Exit code 1 if any file has errors.
const fs = require('fs');
const validator = require('gltf-validator');

async function main() {
  let failed = false;
  for (const file of process.argv.slice(2)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)));
    const errors = report.issues.messages.filter((m) => m.severity === 0);
    failed = failed || report.issues.numErrors > 0;
    console.log(JSON.stringify({ file, errors: report.issues.numErrors, warnings: report.issues.numWarnings, messages: errors }));
  }
  process.exit(failed ? 1 : 0);
}

main().catch((e) => {
  console.error(`gltf validator failed: ${e}`);
  process.exit(2);
});
