// Runs rim.onnx (rim export --format onnx) in ONNX Runtime: npm install onnxruntime-node
// Usage: node onnx_example.js rim.onnx
const ort = require('onnxruntime-node');

async function main(file) {
  const session = await ort.InferenceSession.create(file, { intraOpNumThreads: 1 });
  const [b, , h, w] = session.inputMetadata[0].shape;  // fixed at export
  // RGB in [0, 1], NCHW (here mid-grey), normalised with the ImageNet mean / std of rim.json.
  const mean = [0.485, 0.456, 0.406], std = [0.229, 0.224, 0.225];
  const x = new Float32Array(b * 3 * h * w);
  for (let i = 0; i < x.length; ++i) {
    const c = Math.floor(i / (h * w)) % 3;
    x[i] = (0.5 - mean[c]) / std[c];
  }
  const out = await session.run({ images: new ort.Tensor('float32', x, [b, 3, h, w]) });
  for (const name of session.outputNames) console.log(name, out[name].dims.join('x'));
  // Keypoints are normalised (x, y) in [-1, 1], best first; OpenCV pixels: u = (x + 1) W / 2 - 0.5.
  const [kx, ky] = out.keypoints.data;
  console.log('best keypoint', (kx + 1) * w / 2 - 0.5, (ky + 1) * h / 2 - 0.5);
}

main(process.argv[2]);
