#include "infer/nets/foundation.h"

#include <torch/torch.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <sstream>

#include "data/core/check.h"
#include "infer/core/image.h"
#include "infer/nets/dedode_config.h"
#include "infer/nets/dedode_files.h"
#include "infer/nets/encode.h"
#include "infer/nets/rim_model.h"
#include "infer/weights/load.h"
#include "infer/weights/safetensors.h"

namespace rim::nets {

at::Tensor FingerprintImage(int64_t size) {
  RIM_CHECK(size > 0 && size % 14 == 0)
      << "fingerprint image size must be a positive multiple of 14, got " << size;
  const at::Tensor t = torch::arange(size, torch::kFloat) / float(size);
  const at::Tensor y = t.view({size, 1}).expand({size, size});
  const at::Tensor x = t.view({1, size}).expand({size, size});
  const at::Tensor checker = ((x * 6).floor() + (y * 4).floor()).remainder(2);
  at::Tensor r = 0.5 + 0.25 * torch::sin(17 * x + 5 * y) + 0.2 * checker - 0.1;
  at::Tensor g = 0.5 + 0.3 * torch::cos(11 * y - 7 * x * x) * (1 - 0.5 * checker);
  at::Tensor b = 0.4 + 0.3 * torch::sin(23 * (x - 0.5) * (y - 0.3)) + 0.1 * checker;
  return NormalizeImageNet(torch::stack({r, g, b}).clamp(0, 1));
}

namespace {

// The three models of a foundation folder, each loaded once.
struct FoundationModels {
  VprModel retriever{nullptr};
  DescriptorWithVit descriptor;
  DedodeDetector detector{nullptr};
};

FoundationModels LoadFoundation(const std::string& dir) {
  FoundationModels m;
  m.retriever = BuildVprModel(dir + "/retriever.safetensors", "", 0);
  m.descriptor = LoadDedodeDescriptorFile(dir + "/teacher_descriptor.safetensors");
  RIM_CHECK(m.descriptor.vit) << dir << "/teacher_descriptor.safetensors holds no ViT";
  AttachDinov2(m.descriptor.descriptor, m.descriptor.vit);
  m.detector = LoadDedodeDetectorFile(dir + "/teacher_detector.safetensors");
  return m;
}

weights::TensorMap Fingerprint(FoundationModels& m, int64_t size) {
  torch::NoGradGuard ng;
  const at::Tensor x = FingerprintImage(size).unsqueeze(0);
  weights::TensorMap out;
  out.Set("global", m.retriever->forward(x)[0].contiguous());
  const at::Tensor dense = m.descriptor.descriptor->forward(x)[0];
  out.Set("dense",
          dense
              .index({torch::indexing::Slice(), torch::indexing::Slice(0, torch::indexing::None, 4),
                      torch::indexing::Slice(0, torch::indexing::None, 4)})
              .contiguous());
  const Detections k = m.detector->Detect(x, 64);
  out.Set("keypoints", k.keypoints[0].contiguous());
  out.Set("scores", k.confidence[0].contiguous());
  return out;
}

}  // namespace

weights::TensorMap ComputeFingerprint(const std::string& dir, int64_t size) {
  FoundationModels m = LoadFoundation(dir);
  return Fingerprint(m, size);
}

namespace {

double MaxRel(const at::Tensor& a, const at::Tensor& b) {
  return ((a - b).abs().max() / b.abs().max().clamp_min(1e-12)).item<double>();
}

// The config metadata of a file compared with the options of the model built from it.
void CompareConfig(const std::string& path, const nlohmann::json& built, FingerprintCheck& c) {
  const weights::SafetensorsFile f = weights::ReadSafetensors(path);
  auto it = f.metadata.find("config");
  if (it == f.metadata.end()) {
    c.ok = false;
    c.message += path + ": no config in the metadata; ";
    return;
  }
  const nlohmann::json j = nlohmann::json::parse(it->second, nullptr, false);
  if (j != built) {
    c.ok = false;
    c.message +=
        path + ": recorded config " + j.dump() + " differs from the model's " + built.dump() + "; ";
  }
  for (const char* k : {"recipe", "git_revision"}) {
    if (!f.metadata.count(k)) {
      c.ok = false;
      c.message += path + ": no '" + std::string(k) + "' in the metadata; ";
    }
  }
}

}  // namespace

FingerprintCheck CheckFingerprint(const std::string& dir) {
  FingerprintCheck c;
  const weights::SafetensorsFile ref = weights::ReadSafetensors(dir + "/fingerprint.safetensors");
  FoundationModels m = LoadFoundation(dir);
  const weights::TensorMap now = Fingerprint(m, 112);
  std::ostringstream s;
  const at::Tensor g0 = ref.tensors.At("global").to(torch::kFloat), g1 = now.At("global");
  const double cos = (g0 * g1).sum().item<double>() / (g0.norm() * g1.norm()).item<double>();
  const double dense = MaxRel(now.At("dense"), ref.tensors.At("dense").to(torch::kFloat));
  const double kp = (now.At("keypoints") - ref.tensors.At("keypoints").to(torch::kFloat))
                        .abs()
                        .max()
                        .item<double>();
  s << "global cosine " << cos << ", dense max rel. diff " << dense << ", keypoints max diff "
    << kp;
  if (!(cos > 0.9999) || !(dense < 1e-3) || !(kp < 1e-4)) {
    c.ok = false;
    c.message = "fingerprint differs: " + s.str() + "; ";
  }
  CompareConfig(dir + "/retriever.safetensors", m.retriever->config().ToJson(), c);
  CompareConfig(dir + "/teacher_descriptor.safetensors",
                {{"descriptor", DedodeDescriptorOptionsToJson(m.descriptor.descriptor->options())},
                 {"dinov2", m.descriptor.vit->config().ToJson()}},
                c);
  CompareConfig(dir + "/teacher_detector.safetensors",
                DedodeDetectorOptionsToJson(m.detector->options()), c);
  if (c.ok) c.message = s.str();
  return c;
}

}  // namespace rim::nets
