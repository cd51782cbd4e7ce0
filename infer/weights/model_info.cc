#include "infer/weights/model_info.h"

#include <ATen/ATen.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <set>
#include <sstream>
#include "data/core/strings.h"

namespace rim::weights {
namespace {

// Every prefix P such that P + suffix is a key.
std::vector<std::string> PrefixesOf(const TensorMap& m, const std::string& suffix) {
  std::vector<std::string> out;
  for (const auto& [name, t] : m.items()) {
    if (EndsWith(name, suffix)) {
      const std::string p = name.substr(0, name.size() - suffix.size());
      if (p.empty() || p.back() == '.') out.push_back(p);
    }
  }
  return out;
}

const at::Tensor* Get(const TensorMap& m, const std::string& key, int64_t dims) {
  const at::Tensor* t = m.Find(key);
  return t && t->dim() == dims ? t : nullptr;
}

// Distinct integers N in keys "<prefix>N.<...>".
std::set<int64_t> Indices(const TensorMap& m, const std::string& prefix) {
  std::set<int64_t> out;
  for (const auto& [name, t] : m.items()) {
    if (!StartsWith(name, prefix)) continue;
    size_t i = prefix.size(), j = i;
    while (j < name.size() && std::isdigit(uint8_t(name[j]))) ++j;
    if (j > i && j < name.size() && name[j] == '.' && j - i < 10) {
      out.insert(std::stoll(name.substr(i, j - i)));
    }
  }
  return out;
}

std::string At(const std::string& prefix) { return prefix.empty() ? "" : " at '" + prefix + "'"; }

struct Vit {
  std::string name;  // "DINOv2 ViT-B/14 (12 blocks, width 768)"
  bool standard = false;
  int64_t width = 0, depth = 0, patch = 0;
};

// A DINOv2 ViT whose keys start with `p`, or nullopt-like empty name.
Vit MatchDinoV2(const TensorMap& m, const std::string& p) {
  Vit v;
  const at::Tensor* proj = Get(m, p + "patch_embed.proj.weight", 4);
  const at::Tensor* pos = Get(m, p + "pos_embed", 3);
  if (!proj || !pos || !m.Contains(p + "cls_token") || proj->size(1) != 3) return v;
  v.width = proj->size(0);
  v.patch = proj->size(2);
  int64_t depth = 0;
  bool swiglu = false;
  for (const auto& [name, t] : m.items()) {
    if (StartsWith(name, p + "blocks.") && EndsWith(name, ".norm1.weight")) ++depth;
    if (StartsWith(name, p + "blocks.") && EndsWith(name, ".mlp.w12.weight")) swiglu = true;
  }
  v.depth = depth;
  struct Size {
    const char* letter;
    int64_t width, depth;
  };
  const Size sizes[] = {{"S", 384, 12}, {"B", 768, 12}, {"L", 1024, 24}, {"g", 1536, 40}};
  std::string letter;
  for (const auto& s : sizes) {
    if (s.width == v.width && s.depth == depth) letter = s.letter;
  }
  std::ostringstream o;
  v.standard = !letter.empty() && v.patch == 14;
  if (v.standard) {
    o << "DINOv2 ViT-" << letter << "/14";
  } else {
    o << "DINOv2-style ViT/" << v.patch << ", custom size";
  }
  o << " (" << depth << (depth == 1 ? " block" : " blocks") << ", width " << v.width;
  const int64_t grid = int64_t(std::lround(std::sqrt(double(pos->size(1) - 1))));
  if (grid * grid == pos->size(1) - 1) o << ", " << grid << "x" << grid << " positional grid";
  if (swiglu) o << ", SwiGLU MLP";
  if (const at::Tensor* reg = Get(m, p + "register_tokens", 3)) {
    o << ", " << reg->size(1) << " register tokens";
  }
  o << ")";
  v.name = o.str();
  return v;
}

struct Salad {
  std::string name;
  int64_t channels = 0, clusters = 0, cluster_dim = 0, token_dim = 0;
};

Salad MatchSaladAggregator(const TensorMap& m, const std::string& p) {
  Salad s;
  const at::Tensor* cf0 = Get(m, p + "cluster_features.0.weight", 4);
  const at::Tensor* cf = Get(m, p + "cluster_features.3.weight", 4);
  const at::Tensor* sc = Get(m, p + "score.3.weight", 4);
  const at::Tensor* tf = Get(m, p + "token_features.2.weight", 2);
  if (!cf0 || !cf || !sc || !tf || !m.Contains(p + "dust_bin")) return s;
  s.channels = cf0->size(1);
  s.clusters = sc->size(0);
  s.cluster_dim = cf->size(0);
  s.token_dim = tf->size(0);
  std::ostringstream o;
  o << "SALAD aggregator (" << s.channels << " input channels, " << s.clusters << " clusters x "
    << s.cluster_dim << " dims + " << s.token_dim
    << "-d token = " << s.clusters * s.cluster_dim + s.token_dim << "-d descriptor)";
  s.name = o.str();
  return s;
}

std::string VggName(int64_t convs) {
  switch (convs) {
    case 8:
      return "VGG11";
    case 10:
      return "VGG13";
    case 13:
      return "VGG16";
    case 16:
      return "VGG19";
    default:
      return "VGG (" + std::to_string(convs) + " convolutions)";
  }
}

int64_t CountConvs(const TensorMap& m, const std::string& prefix) {
  int64_t n = 0;
  for (const auto& [name, t] : m.items()) {
    if (StartsWith(name, prefix) && EndsWith(name, ".weight") && t.dim() == 4) ++n;
  }
  return n;
}

}  // namespace

std::vector<ModuleCount> CountByTopLevelModule(const TensorMap& tensors) {
  std::vector<ModuleCount> out;
  for (const auto& [name, t] : tensors.items()) {
    const std::string top = name.substr(0, name.find('.'));
    auto it = std::find_if(out.begin(), out.end(), [&](const auto& c) { return c.name == top; });
    if (it == out.end()) {
      out.push_back({top, 0, 0});
      it = out.end() - 1;
    }
    it->tensors += 1;
    it->elements += t.numel();
  }
  return out;
}

std::vector<std::string> IdentifyModels(const TensorMap& m) {
  std::vector<std::string> out;
  std::vector<std::string> claimed;  // prefixes explained by a composite model
  auto is_claimed = [&](const std::string& p) {
    return std::any_of(claimed.begin(), claimed.end(),
                       [&](const std::string& c) { return StartsWith(p, c); });
  };

  // SALAD VPR model: DINOv2 backbone at backbone.model. + aggregator.
  for (const std::string& q : PrefixesOf(m, "aggregator.dust_bin")) {
    Vit vit = MatchDinoV2(m, q + "backbone.model.");
    Salad agg = MatchSaladAggregator(m, q + "aggregator.");
    if (vit.name.empty() || agg.name.empty()) continue;
    std::ostringstream o;
    const bool paper = vit.standard && vit.width == 768 && vit.depth == 12 && agg.clusters == 64 &&
                       agg.cluster_dim == 128 && agg.token_dim == 256 && agg.channels == 768;
    o << (paper ? "SALAD dino_salad (DINOv2 ViT-B/14 + SALAD, 8448-d descriptor)"
                : "SALAD VPR model")
      << At(q) << ": backbone " << vit.name << "; " << agg.name;
    out.push_back(o.str());
    claimed.push_back(q + "backbone.");
    claimed.push_back(q + "aggregator.");
  }

  // DeDoDe detector / descriptor: a VGG encoder plus ConvRefiner decoder layers. The RIM student
  // has G's layout but its top ("14") stage takes the DINOv2-B width (native-768) or an adapter.
  for (const std::string& r : PrefixesOf(m, "decoder.layers.1.out_conv.weight")) {
    const at::Tensor* out_conv = Get(m, r + "decoder.layers.1.out_conv.weight", 4);
    const bool g = m.Contains(r + "encoder.vgg.layers.0.weight");
    if (!out_conv || !(g || m.Contains(r + "encoder.layers.0.weight"))) continue;
    const int64_t hidden = int64_t(Indices(m, r + "decoder.layers.1.hidden_blocks.").size());
    const auto scales = Indices(m, r + "decoder.layers.");
    // DeDoDe keeps vgg*_bn().features up to the 4th pool: 6/8/10/12 convolutions.
    const int64_t convs = CountConvs(m, r + (g ? "encoder.vgg.layers." : "encoder.layers."));
    const std::string vgg = convs == 6    ? "VGG11-BN"
                            : convs == 8  ? "VGG13-BN"
                            : convs == 10 ? "VGG16-BN"
                            : convs == 12 ? "VGG19-BN"
                                          : "VGG-BN (" + std::to_string(convs) + " convolutions)";
    const at::Tensor* top = Get(m, r + "decoder.layers.14.block1.0.weight", 4);
    const at::Tensor* adapter = m.Find(r + "adapter.0.weight");
    const bool student = g && (adapter != nullptr || (top && top->size(1) != 1024));
    std::ostringstream o;
    const int64_t channels = out_conv->size(0);
    if (student) {
      const std::string bridge = !adapter              ? "native top stage"
                                 : adapter->dim() == 4 ? "1x1-conv adapter"
                                                       : "MLP adapter";
      o << "RIM student decoder (" << channels - 1 << "-d descriptions, " << bridge << ", "
        << (adapter ? adapter->size(1) : top->size(1)) << "-d shared ViT tokens)";
    } else if (channels <= 2) {
      o << "DeDoDe detector";
      if (!g && hidden == 8) o << " L";
      if (!g && hidden == 5) o << " B";
    } else {
      o << "DeDoDe descriptor " << (g ? "G" : "B") << " (" << channels - 1 << "-d descriptions"
        << (g ? "; its frozen DINOv2 ViT-L/14 is a separate file" : "") << ")";
    }
    o << At(r) << ": " << vgg << " encoder" << (g && !student ? " + DINOv2" : "") << ", "
      << scales.size() << " decoder scales, " << hidden << " hidden blocks";
    out.push_back(o.str());
    claimed.push_back(r + "encoder.");
    claimed.push_back(r + "decoder.");
    if (student) claimed.push_back(r + "adapter.");
  }

  for (const std::string& p : PrefixesOf(m, "patch_embed.proj.weight")) {
    if (is_claimed(p)) continue;
    Vit vit = MatchDinoV2(m, p);
    if (!vit.name.empty()) out.push_back(vit.name + At(p));
  }
  for (const std::string& p : PrefixesOf(m, "dust_bin")) {
    if (is_claimed(p)) continue;
    Salad agg = MatchSaladAggregator(m, p);
    if (!agg.name.empty()) out.push_back(agg.name + At(p));
  }
  // torchvision VGG (features.*) and the DeDoDe VGG19-BN encoder alone (layers.* = features[:40]).
  for (const char* part : {"features.", "layers."}) {
    for (std::string p : PrefixesOf(m, std::string(part) + "0.weight")) {
      if (is_claimed(p)) continue;
      const at::Tensor* first = Get(m, p + part + "0.weight", 4);
      if (!first || first->size(0) != 64 || first->size(1) != 3) continue;
      const int64_t convs = CountConvs(m, p + part);
      const bool bn = m.Contains(p + part + "1.running_var");
      const bool classifier = m.Contains(p + "classifier.6.weight");
      std::string name;
      if (std::string(part) == "layers.") {
        if (!(bn && convs == 12)) continue;
        name = "DeDoDe VGG19-BN encoder (vgg19_bn features[:40], 12 convolutions)";
      } else {
        name = "torchvision " + VggName(convs) + (bn ? "-BN" : "") +
               (classifier ? "" : " (features only)");
      }
      out.push_back(name + At(p));
    }
  }
  return out;
}

}  // namespace rim::weights
