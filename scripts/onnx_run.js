#!/usr/bin/env node
// Runs an ONNX file (rim export --format onnx) with ONNX Runtime's CPU provider (npm package
// onnxruntime-node) on raw inputs, writes every output as a raw little-endian file, and can time it.
//
//   node scripts/onnx_run.js MODEL IN_DIR OUT_DIR [--threads N] [--warmup W] [--runs R]
//   node scripts/onnx_run.js --probe            prints "onnxruntime-node <version>" or fails
//
// IN_DIR/inputs.json:   [{"name": "images", "file": "images.bin", "dims": [1, 3, 112, 112],
//                         "type": "float32"}]          (type float32 | int64)
// OUT_DIR/outputs.json: {"outputs": [{"name", "file", "dims", "type"}, ...],
//                        "timing": {"threads", "warmup", "runs", "median_ms", "ms": [...],
//                                   "peak_rss_kib"}}   (with --runs: also printed, with the median)
// onnxruntime-node is looked up as usual (NODE_PATH, node_modules) and then in the repository's
// .ort/node_modules, where scripts/setup installs it.
'use strict';
const fs = require('fs');
const path = require('path');

function loadOrt() {
  const local = path.join(__dirname, '..', '.ort', 'node_modules', 'onnxruntime-node');
  const missing = (e, name) => e && e.code === 'MODULE_NOT_FOUND' && String(e.message).includes(name);
  try {
    return require('onnxruntime-node');
  } catch (e) {
    if (!missing(e, 'onnxruntime-node')) throw e;
  }
  try {
    return require(local);
  } catch (e) {
    if (!missing(e, local)) throw e;
    throw new Error(`onnxruntime-node is not installed: run scripts/setup (looked in NODE_PATH, node_modules and ${local})`);
  }
}

function ortVersion(ort) {
  try {
    const pkg = require.resolve('onnxruntime-node/package.json', {
      paths: [path.join(__dirname, '..', '.ort', 'node_modules'), ...module.paths],
    });
    return JSON.parse(fs.readFileSync(pkg, 'utf8')).version;
  } catch (e) {
    return (ort.env && ort.env.versions && ort.env.versions.node) || 'unknown';
  }
}

function median(xs) {
  const s = [...xs].sort((a, b) => a - b);
  const n = s.length;
  return n % 2 ? s[(n - 1) / 2] : (s[n / 2 - 1] + s[n / 2]) / 2;
}

async function main() {
  const argv = process.argv.slice(2);
  const opt = { threads: 1, warmup: 0, runs: 0 };
  const pos = [];
  for (let i = 0; i < argv.length; ++i) {
    const a = argv[i];
    if (a === '--probe') opt.probe = true;
    else if (a === '--threads') opt.threads = parseInt(argv[++i], 10);
    else if (a === '--warmup') opt.warmup = parseInt(argv[++i], 10);
    else if (a === '--runs') opt.runs = parseInt(argv[++i], 10);
    else if (a.startsWith('--')) throw new Error(`unknown option ${a}`);
    else pos.push(a);
  }
  const ort = loadOrt();
  if (opt.probe) {
    console.log(`onnxruntime-node ${ortVersion(ort)}`);
    return;
  }
  if (pos.length !== 3) throw new Error('usage: onnx_run.js MODEL IN_DIR OUT_DIR [--threads N] [--warmup W] [--runs R]');
  const [model, inDir, outDir] = pos;
  const session = await ort.InferenceSession.create(model, {
    executionProviders: ['cpu'],
    intraOpNumThreads: opt.threads,
    interOpNumThreads: 1,
    executionMode: 'sequential',
    graphOptimizationLevel: 'all',
  });
  const feeds = {};
  for (const s of JSON.parse(fs.readFileSync(path.join(inDir, 'inputs.json'), 'utf8'))) {
    const buf = fs.readFileSync(path.join(inDir, s.file));
    const ab = buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength);
    const data = s.type === 'int64' ? new BigInt64Array(ab) : new Float32Array(ab);
    feeds[s.name] = new ort.Tensor(s.type, data, s.dims);
  }
  let results = await session.run(feeds);
  for (let i = 0; i < opt.warmup; ++i) results = await session.run(feeds);
  const ms = [];
  for (let i = 0; i < opt.runs; ++i) {
    const t0 = process.hrtime.bigint();
    results = await session.run(feeds);
    ms.push(Number(process.hrtime.bigint() - t0) / 1e6);
  }
  fs.mkdirSync(outDir, { recursive: true });
  const outputs = [];
  for (const name of session.outputNames) {
    const t = results[name];
    const file = `${name}.bin`;
    fs.writeFileSync(path.join(outDir, file), Buffer.from(t.data.buffer, t.data.byteOffset, t.data.byteLength));
    outputs.push({ name, file, dims: t.dims, type: t.type });
  }
  const report = { outputs, onnxruntime_node: ortVersion(ort) };
  if (opt.runs > 0) {
    report.timing = { threads: opt.threads, warmup: opt.warmup, runs: opt.runs, median_ms: median(ms), ms };
    console.log(`median ${median(ms).toFixed(2)} ms over ${opt.runs} runs (${opt.threads} thread(s), ${opt.warmup} warm-up)`);
    // maxRSS (KiB): the peak of this process, which did nothing but load the model and run it.
    const maxRss = process.resourceUsage().maxRSS;
    report.timing.peak_rss_kib = maxRss;
    console.log(`peak RSS ${(maxRss / 1024).toFixed(0)} MiB (maxRSS of the node process: ONNX Runtime, the session and its runs)`);
  }
  fs.writeFileSync(path.join(outDir, 'outputs.json'), JSON.stringify(report, null, 1));
}

main().catch((e) => {
  console.error(`onnx_run: ${e && e.message ? e.message : e}`);
  process.exit(1);
});
