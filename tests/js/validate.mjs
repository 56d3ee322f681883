#!/usr/bin/env node
// Run the Khronos glTF validator on each FILE and print one JSON document:
//   {"files": [{"file", "numErrors", "numWarnings", "numInfos", "numHints", "messages": [{code,
//               message, pointer, offset, severity (0 error, 1 warning, 2 info, 3 hint),
//               severityName}], "info", "error"?}]}
// External URIs of a .gltf are resolved relative to the file. Exit status: 0 if every file has
// zero validator errors, 1 if any has errors (or could not be read), 2 on bad usage.
import { readFile } from 'node:fs/promises';
import path from 'node:path';
import validator from 'gltf-validator';

const SEVERITY = ['error', 'warning', 'info', 'hint'];

async function validateFile(file) {
  const abs = path.resolve(file);
  const dir = path.dirname(abs);
  const result = { file };
  try {
    const bytes = new Uint8Array(await readFile(abs));
    const report = await validator.validateBytes(bytes, {
      uri: path.basename(abs),
      maxIssues: 0, // unlimited
      externalResourceFunction: (uri) =>
        readFile(path.resolve(dir, decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
    });
    const issues = report.issues || {};
    result.numErrors = issues.numErrors ?? 0;
    result.numWarnings = issues.numWarnings ?? 0;
    result.numInfos = issues.numInfos ?? 0;
    result.numHints = issues.numHints ?? 0;
    result.truncated = !!issues.truncated;
    result.messages = (issues.messages || []).map((m) => ({
      code: m.code,
      message: m.message,
      pointer: m.pointer ?? null,
      offset: m.offset ?? null,
      severity: m.severity, // the validator's number: 0 error, 1 warning, 2 info, 3 hint
      severityName: SEVERITY[m.severity] ?? String(m.severity),
    }));
    result.validatorVersion = report.validatorVersion;
    result.info = report.info ?? null;
  } catch (e) {
    // validateBytes rejects on I/O problems (including a missing external resource)
    result.numErrors = 1;
    result.numWarnings = 0;
    result.numInfos = 0;
    result.numHints = 0;
    result.messages = [];
    result.error = String(e && e.message ? e.message : e);
  }
  return result;
}

const files = process.argv.slice(2);
if (!files.length) {
  process.stderr.write('usage: node validate.mjs FILE...\n');
  process.exit(2);
}
const out = [];
for (const f of files) out.push(await validateFile(f));
process.stdout.write(JSON.stringify({ files: out }, null, 2) + '\n');
process.exitCode = out.some((r) => r.numErrors > 0 || r.error) ? 1 : 0;
