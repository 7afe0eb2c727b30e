// node validate.mjs FILE.glb ...: the Khronos glTF-Validator's report of each file, as one JSON
// object per line ({"file", "errors", "warnings", "infos", "hints", "messages": [...]}); exits 1
// when a file has an error or a warning, 2 when a file cannot be read.
import { readFile } from "node:fs/promises";
import validator from "gltf-validator";

let status = 0;
for (const file of process.argv.slice(2)) {
  let data;
  try {
    data = new Uint8Array(await readFile(file));
  } catch (err) {
    console.error(`validate: cannot read ${file}: ${err.message}`);
    status = 2;
    continue;
  }
  const report = await validator.validateBytes(data, { uri: file, maxIssues: 0 });
  const n = report.issues;
  console.log(
    JSON.stringify({
      file,
      errors: n.numErrors,
      warnings: n.numWarnings,
      infos: n.numInfos,
      hints: n.numHints,
      messages: n.messages.map((m) => ({ code: m.code, severity: m.severity, pointer: m.pointer, message: m.message })),
    }),
  );
  if ((n.numErrors || n.numWarnings) && status === 0) status = 1;
}
process.exit(status);
