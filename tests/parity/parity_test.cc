#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "infer/weights/load.h"
#include "infer/weights/safetensors.h"
#include "tests/parity/parity.h"
#include "tests/test_util.h"

namespace rim::parity {
namespace fs = std::filesystem;

std::map<std::string, ComputeFn>& MutableRegistry() {
  static std::map<std::string, ComputeFn> registry;
  return registry;
}
void Register(const std::string& component, ComputeFn fn) {
  MutableRegistry()[component] = std::move(fn);
}
const std::map<std::string, ComputeFn>& Registry() { return MutableRegistry(); }

namespace {

std::string CasesDir() { return test::ReferenceDir() + "/cases"; }

std::vector<std::string> ListCases() {
  std::vector<std::string> names;
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(CasesDir(), ec)) {
    if (entry.is_directory() && fs::exists(entry.path() / "case.json")) {
      names.push_back(entry.path().filename().string());
    }
  }
  std::sort(names.begin(), names.end());
  return names;
}

void RunCase(const std::string& name) {
  const fs::path dir = fs::path(CasesDir()) / name;
  Case c;
  c.name = name;
  c.dir = dir.string();
  {
    std::ifstream in(dir / "case.json");
    c.spec = nlohmann::json::parse(in);
  }
  const std::string component = c.spec.at("component");
  auto it = Registry().find(component);
  // A component without an implementation (a *_parity.cc dropped from the build) fails, never
  // skips.
  ASSERT_TRUE(it != Registry().end())
      << "case " << name << ": no implementation registered for component " << component;
  c.io = weights::ReadSafetensors((dir / "io.safetensors").string()).tensors;
  if (c.spec.contains("extra_weights")) {
    for (auto e = c.spec["extra_weights"].begin(); e != c.spec["extra_weights"].end(); ++e) {
      // A file name, or a list of files holding the same tensors (the first is read).
      std::string file = e.value().is_string() ? e.value().get<std::string>() : e.key();
      if (e.value().is_array() && !e.value().empty()) file = e.value()[0].get<std::string>();
      c.extra[e.key()] = weights::ReadTensorFile((dir / file).string()).tensors;
    }
  }
  std::vector<std::string> weight_files;
  for (const auto& f : c.spec.value("weights_files", nlohmann::json::array())) {
    weight_files.push_back(f.get<std::string>());
  }
  if (weight_files.empty()) weight_files.push_back("");  // weight-free components

  const double atol = c.spec.value("atol", 1e-4);
  const double rtol = c.spec.value("rtol", 1e-4);
  const auto per_output = c.spec.value("per_output_atol", nlohmann::json::object());
  for (const std::string& wf : weight_files) {
    c.weights_file = wf;
    c.weights =
        wf.empty() ? weights::TensorMap() : weights::ReadTensorFile((dir / wf).string()).tensors;
    weights::TensorMap got = it->second(c);
    double max_err = 0.0;
    bool ok = true;
    for (const auto& out_name_json : c.spec.at("outputs")) {
      const std::string out = out_name_json.get<std::string>();
      const at::Tensor& ref = c.io.At(out);
      const at::Tensor* y = got.Find(out);
      if (!y) {
        ADD_FAILURE() << name << " [" << wf << "]: output " << out << " not computed";
        ok = false;
        continue;
      }
      if (y->sizes() != ref.sizes()) {
        ADD_FAILURE() << name << " [" << wf << "]: output " << out << " has shape " << y->sizes()
                      << ", reference " << ref.sizes();
        ok = false;
        continue;
      }
      at::Tensor yc = y->detach().to(torch::kCPU);
      if (!at::isFloatingType(ref.scalar_type())) {
        bool equal = at::equal(yc.to(ref.scalar_type()), ref);
        if (!equal) {
          int64_t diff = (yc.to(ref.scalar_type()) != ref).sum().item<int64_t>();
          ADD_FAILURE() << name << " [" << wf << "]: integer output " << out << " differs at "
                        << diff << " of " << ref.numel() << " places";
          ok = false;
        }
        continue;
      }
      const double a = per_output.value(out, atol);
      at::Tensor r64 = ref.to(torch::kDouble), y64 = yc.to(torch::kDouble);
      at::Tensor err = (y64 - r64).abs();
      double e = err.numel() ? err.max().item<double>() : 0.0;
      max_err = std::max(max_err, e);
      at::Tensor bad = err > (a + rtol * r64.abs());
      int64_t nbad = bad.sum().item<int64_t>();
      bool finite = at::isfinite(y64).all().item<bool>();
      if (nbad > 0 || !finite) {
        ADD_FAILURE() << name << " [" << wf << "]: output " << out << " max_abs_err=" << e
                      << " exceeds atol " << a << " + rtol " << rtol << " at " << nbad << " of "
                      << ref.numel() << " elements" << (finite ? "" : " (non-finite values)");
        ok = false;
      }
    }
    std::printf("parity %s%s%s %s max_abs_err=%.3g\n", name.c_str(), wf.empty() ? "" : " [",
                wf.empty() ? "" : (wf + "]").c_str(), ok ? "ok" : "FAILED", max_err);
    std::fflush(stdout);
  }
}

class CaseTest : public ::testing::Test {
 public:
  explicit CaseTest(std::string name) : name_(std::move(name)) {}
  void TestBody() override { RunCase(name_); }

 private:
  std::string name_;
};

class NoCasesTest : public ::testing::Test {
  void TestBody() override {
    FAIL() << "no parity cases found under " << CasesDir()
           << " (set RIM_REFERENCE_DIR to the fixture root)";
  }
};

class MissingCaseTest : public ::testing::Test {
 public:
  explicit MissingCaseTest(std::string name) : name_(std::move(name)) {}
  void TestBody() override { FAIL() << "no parity case " << name_ << " under " << CasesDir(); }

 private:
  std::string name_;
};

// Every case of the root, or with RIM_PARITY_CASE=<case> (how ctest runs them: parity_cases.cmake)
// only that one; a run that would check no case registers a failing test instead.
struct RegisterCases {
  RegisterCases() {
    auto names = ListCases();
    if (const char* only = std::getenv("RIM_PARITY_CASE"); only && *only) {
      const std::string n = only;
      if (std::find(names.begin(), names.end(), n) == names.end()) {
        ::testing::RegisterTest("parity", n.c_str(), nullptr, nullptr, __FILE__, __LINE__,
                                [n]() -> ::testing::Test* { return new MissingCaseTest(n); });
        return;
      }
      names = {n};
    }
    if (names.empty()) {
      ::testing::RegisterTest("parity", "no_cases", nullptr, nullptr, __FILE__, __LINE__,
                              []() -> ::testing::Test* { return new NoCasesTest; });
    }
    for (const auto& n : names) {
      ::testing::RegisterTest("parity", n.c_str(), nullptr, nullptr, __FILE__, __LINE__,
                              [n]() -> ::testing::Test* { return new CaseTest(n); });
    }
  }
};
RegisterCases register_cases;

}  // namespace
}  // namespace rim::parity
