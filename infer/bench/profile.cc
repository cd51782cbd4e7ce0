#include "infer/bench/profile.h"

#include <ATen/record_function.h>
#include <torch/csrc/autograd/profiler_legacy.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <fmt/format.h>
#include <map>

#include "data/core/check.h"
#include "infer/bench/bench.h"
#include "infer/core/device.h"
#include "infer/nets/rim_model.h"

namespace rim::bench {
namespace {

namespace prof = torch::autograd::profiler;

constexpr const char* kRoot = "rim::forward";  // the scope around each profiled pass

template <typename Fn>
double BestSeconds(int runs, Fn&& fn) {
  fn();  // warm-up: first-touch pages, oneDNN primitive caches
  double best = 1e300;
  for (int i = 0; i < runs; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    fn();
    best = std::min(best,
                    std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  return best;
}

// The path of the stage scope "rim::<name>" opened inside `stack` (frames with `stage` and
// `path`): its innermost enclosing stage's path, "/", and <name> ("detector/vgg").
template <typename Frames>
std::string StagePath(const Frames& stack, const std::string& scope) {
  for (auto it = stack.rbegin(); it != stack.rend(); ++it) {
    if (it->stage) return it->path + "/" + scope.substr(5);
  }
  return scope.substr(5);
}

struct Acc {
  double us = 0, flops = 0, calls = 0;
};

struct Frame {
  std::string name, path;  // path: "" for the root and operators, "vit/attention" for stages
  bool stage = false;
  double start_us = 0;
  double own_flops = 0;    // what the profiler counted for this operator itself
  double child_flops = 0;  // what the operators and stages inside it counted
  // An operator the profiler counts (conv2d, mm, ...) is its own work; one it does not count (a
  // stage, linear, an autocast wrapper re-dispatching conv2d) is the sum of what it calls, so
  // nothing is counted twice.
  double Flops() const { return own_flops > 0 ? own_flops : child_flops; }
};

// Folds the profiler's push/pop events into per-stage and per-operator sums (inclusive time and
// FLOPs; an operator is counted where it is called from a stage or from the root, not again for
// the operators it calls).
void Fold(prof::thread_event_lists& lists, std::vector<std::string>& order,
          std::map<std::string, Acc>& stages, std::map<std::string, Acc>& ops, Acc& root) {
  for (auto& list : lists) {
    std::vector<Frame> stack;
    for (prof::LegacyEvent& e : list) {
      if (e.kind() == prof::EventKind::PushRange) {
        Frame f;
        f.name = e.name();
        f.start_us = e.cpuUs();
        f.own_flops = static_cast<double>(e.flops());
        if (f.name != kRoot && f.name.rfind("rim::", 0) == 0) {
          f.stage = true;
          f.path = StagePath(stack, f.name);
          if (!stages.count(f.path)) {
            order.push_back(f.path);
            stages[f.path];
          }
        }
        stack.push_back(std::move(f));
      } else if (e.kind() == prof::EventKind::PopRange) {
        if (stack.empty()) continue;
        Frame f = std::move(stack.back());
        stack.pop_back();
        const double us = e.cpuUs() - f.start_us;
        if (!stack.empty()) stack.back().child_flops += f.Flops();
        if (f.name == kRoot) {
          root.us += us;
          root.flops += f.Flops();
          root.calls += 1;
        } else if (f.stage) {
          Acc& a = stages[f.path];
          a.us += us;
          a.flops += f.Flops();
          a.calls += 1;
        } else if (!stack.empty() && (stack.back().stage || stack.back().name == kRoot)) {
          Acc& a = ops[f.name];
          a.us += us;
          a.flops += f.Flops();
          a.calls += 1;
        }
      }
    }
  }
}

// The timing pass: a thread-local RecordFunction observer that only takes the time of each
// stage and of each operator called directly from a stage or from the root (no inputs, shapes or
// events are recorded). LibTorch's profiler, which the FLOPs come from, slows the forward several
// times over (its per-event bookkeeping), so its times are not the ones reported.
struct TimingFrame {
  const char* name;
  std::string path;
  bool stage, root;
  std::chrono::steady_clock::time_point start;
};
struct Timings {
  std::vector<TimingFrame> stack;
  std::vector<std::string> order;
  std::map<std::string, Acc> stages, ops;
  Acc root;
};
thread_local Timings* timings = nullptr;

std::unique_ptr<at::ObserverContext> OnStart(const at::RecordFunction& fn) {
  Timings* t = timings;
  if (t == nullptr) return nullptr;
  TimingFrame f{fn.name(), {}, false, false, {}};
  const std::string name = f.name;
  if (name == kRoot) {
    f.root = true;
  } else if (fn.scope() == at::RecordScope::USER_SCOPE && name.rfind("rim::", 0) == 0) {
    f.stage = true;
    f.path = StagePath(t->stack, name);
    if (!t->stages.count(f.path)) {
      t->order.push_back(f.path);
      t->stages[f.path];
    }
  }
  f.start = std::chrono::steady_clock::now();
  t->stack.push_back(std::move(f));
  return nullptr;
}

void OnEnd(const at::RecordFunction&, at::ObserverContext*) {
  Timings* t = timings;
  if (t == nullptr || t->stack.empty()) return;
  const auto now = std::chrono::steady_clock::now();
  TimingFrame f = std::move(t->stack.back());
  t->stack.pop_back();
  const double us = std::chrono::duration<double, std::micro>(now - f.start).count();
  Acc* a = nullptr;
  if (f.root) {
    a = &t->root;
  } else if (f.stage) {
    a = &t->stages[f.path];
  } else if (!t->stack.empty() && (t->stack.back().stage || t->stack.back().root)) {
    a = &t->ops[f.name];
  }
  if (a != nullptr) {
    a->us += us;
    a->calls += 1;
  }
}

}  // namespace

void ProfileOptions::Check() const {
  RIM_CHECK(preset == "paper" || preset == "tiny")
      << "rim bench --profile: --model must be paper or tiny, got '" << preset << "'";
  RIM_CHECK(size > 0 && size % 14 == 0)
      << "rim bench --profile: --size must be a positive multiple of 14, got " << size;
  RIM_CHECK(num_keypoints > 0 && num_keypoints <= int64_t(size) * size)
      << "rim bench --profile: --keypoints must lie in 1.." << int64_t(size) * size;
  RIM_CHECK(warmup >= 0 && runs > 0) << "rim bench --profile needs --runs > 0 and --warmup >= 0";
  RIM_CHECK(gemm_size >= 0) << "rim bench --profile: the GEMM side must be >= 0";
  RIM_CHECK(device.is_cpu())
      << "rim bench --profile times CPU operators (LibTorch's CPU profiler); on " << device.str()
      << " use the vendor's profiler (e.g. Nsight Systems) around rim bench --rim";
}

namespace {

std::vector<MachineFigure> MeasureMachine(int gemm_size, int runs, const c10::Device& device) {
  std::vector<MachineFigure> out;
  c10::InferenceMode guard;
  torch::manual_seed(0);
  const auto fp32 = torch::TensorOptions().device(device);
  if (gemm_size > 0) {
    const int64_t n = gemm_size;
    const double flops = 2.0 * n * n * n;
    for (const auto type : {torch::kFloat32, torch::kBFloat16}) {
      const at::Tensor a = torch::randn({n, n}, fp32).to(type),
                       b = torch::randn({n, n}, fp32).to(type);
      const double s = BestSeconds(runs, [&] { (void)torch::mm(a, b); });
      out.push_back({fmt::format("{} GEMM {}^3", type == torch::kFloat32 ? "fp32" : "bf16", n),
                     flops / s * 1e-9});
    }
  }
  // A VGG19 block-3 convolution (256 -> 256 channels, 3x3, 80 x 80: a 322 px input at 1/4).
  const int64_t c = 256, h = 80;
  const double flops = 2.0 * h * h * c * c * 9;
  for (const auto type : {torch::kFloat32, torch::kBFloat16}) {
    const at::Tensor x = torch::randn({1, c, h, h}, fp32).to(type),
                     w = torch::randn({c, c, 3, 3}, fp32).to(type);
    const double s = BestSeconds(runs, [&] {
      (void)torch::conv2d(x, w, {}, /*stride=*/{1, 1}, /*padding=*/{1, 1});
    });
    out.push_back({fmt::format("{} conv 3x3 {}->{} at {}x{}",
                               type == torch::kFloat32 ? "fp32" : "bf16", c, c, h, h),
                   flops / s * 1e-9});
  }
  return out;
}

}  // namespace

ProfileReport RunProfile(const ProfileOptions& o) {
  o.Check();
  ProfileReport report;
  report.runtime = RuntimeSummary() + ", precision " + PrecisionName(o.precision);
  report.runs = o.runs;
  report.precision = PrecisionName(o.precision);
  report.what = fmt::format("RimModel {} {}x{}, {} keypoints, batch 1", o.preset, o.size, o.size,
                            o.num_keypoints);
  report.machine = MeasureMachine(o.gemm_size, 3, o.device);
  // The reference of the "of GEMM" column: the GEMM of the precision profiled.
  if (o.gemm_size > 0)
    report.gemm_gflop_per_s =
        report.machine[o.precision == Precision::kBFloat16 ? 1 : 0].gflop_per_s;

  c10::InferenceMode guard;
  nets::RimModelSources sources;
  sources.preset = o.preset;
  nets::RimModel model = nets::BuildRimModel(sources);
  model->to(o.device);
  AutocastGuard autocast(o.precision, o.device);
  torch::manual_seed(o.size);
  const at::Tensor x = torch::randn({1, 3, o.size, o.size}).to(o.device);
  for (int i = 0; i < o.warmup; ++i) model->forward(x, o.num_keypoints, true);

  // Plain passes (no observer): what the forward costs, to compare the observed passes with.
  std::vector<double> plain;
  for (int i = 0; i < o.runs; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    model->forward(x, o.num_keypoints, true);
    plain.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(plain.begin(), plain.end());
  report.plain_ms = plain[plain.size() / 2];

  // Timed passes: stages and top-level operators through the light observer.
  Timings t;
  timings = &t;
  const at::CallbackHandle handle = at::addThreadLocalCallback(
      at::RecordFunctionCallback(&OnStart, &OnEnd)
          .scopes({at::RecordScope::FUNCTION, at::RecordScope::USER_SCOPE}));
  try {
    for (int i = 0; i < o.runs; ++i) {
      RECORD_USER_SCOPE(kRoot);
      model->forward(x, o.num_keypoints, true);
    }
  } catch (...) {
    at::removeCallback(handle);
    timings = nullptr;
    throw;
  }
  at::removeCallback(handle);
  timings = nullptr;
  RIM_CHECK(t.root.calls == o.runs)
      << "rim bench --profile: the observer saw " << t.root.calls << " of " << o.runs << " passes";

  // One pass under LibTorch's profiler: the FLOPs of every operator it counts (deterministic, so
  // one pass gives them), folded by stage and operator.
  const torch::profiler::impl::ProfilerConfig config(
      torch::profiler::impl::ProfilerState::CPU, /*report_input_shapes=*/true,
      /*profile_memory=*/false, /*with_stack=*/false, /*with_flops=*/true);
  prof::enableProfilerLegacy(config);
  prof::thread_event_lists lists;
  try {
    RECORD_USER_SCOPE(kRoot);
    model->forward(x, o.num_keypoints, true);
  } catch (...) {
    prof::disableProfilerLegacy();
    throw;
  }
  lists = prof::disableProfilerLegacy();
  std::vector<std::string> flop_order;
  std::map<std::string, Acc> flop_stages, flop_ops;
  Acc flop_root;
  Fold(lists, flop_order, flop_stages, flop_ops, flop_root);

  const double per = 1.0 / o.runs;
  auto flops = [](const std::map<std::string, Acc>& m, const std::string& k) {
    const auto it = m.find(k);
    return it == m.end() ? 0.0 : it->second.flops * 1e-9;
  };
  report.total_ms = t.root.us * 1e-3 * per;
  report.total_gflop = flop_root.flops * 1e-9;
  for (const std::string& p : t.order) {
    const Acc& a = t.stages.at(p);
    report.stages.push_back({p, static_cast<int>(std::count(p.begin(), p.end(), '/')),
                             a.us * 1e-3 * per, flops(flop_stages, p), a.calls * per});
  }
  for (const auto& [name, a] : t.ops)
    report.ops.push_back({name, 0, a.us * 1e-3 * per, flops(flop_ops, name), a.calls * per});
  std::sort(report.ops.begin(), report.ops.end(),
            [](const ProfileRow& a, const ProfileRow& b) { return a.ms > b.ms; });
  return report;
}

std::string FormatProfileReport(const ProfileReport& r) {
  std::string s = "runtime: " + r.runtime + "\n";
  s += "machine, measured in this run (best of 3):";
  for (const MachineFigure& m : r.machine)
    s += fmt::format("\n  {:<34} {:>8.1f} GFLOP/s", m.what, m.gflop_per_s);
  s += "\n";
  const double ref = r.gemm_gflop_per_s;
  auto row = [&](const std::string& name, double ms, double gflop, double calls) {
    const double rate = ms > 0 ? gflop / (ms * 1e-3) : 0;
    return fmt::format("{:<40} {:>9.1f} {:>6.1f}% {:>8.3f} {:>9} {:>7} {:>7}\n", name, ms,
                       r.total_ms > 0 ? 100 * ms / r.total_ms : 0, gflop,
                       gflop > 0 ? fmt::format("{:.1f}", rate) : "-",
                       gflop > 0 && ref > 0 ? fmt::format("{:.0f}%", 100 * rate / ref) : "-",
                       fmt::format("{:g}", calls));
  };
  const std::string head = fmt::format("{:<40} {:>9} {:>7} {:>8} {:>9} {:>7} {:>7}\n", "", "ms",
                                       "share", "GFLOP", "GFLOP/s", "of GEMM", "calls");
  s += "\n" + r.what +
       ", per pass, by stage (nested stages indented; 'of GEMM': GFLOP/s as a "
       "share of the " +
       r.precision + " GEMM above):\n";
  s += head;
  double top_ms = 0, top_gflop = 0;
  for (const ProfileRow& st : r.stages) {
    const std::string leaf = st.name.substr(st.name.rfind('/') + 1);
    s += row(std::string(2 * st.depth, ' ') + leaf, st.ms, st.gflop, st.calls);
    if (st.depth == 0) {
      top_ms += st.ms;
      top_gflop += st.gflop;
    }
  }
  s += row("(outside the marked stages)", r.total_ms - top_ms, r.total_gflop - top_gflop, 1);
  s += row("total", r.total_ms, r.total_gflop, 1);
  s += fmt::format("(the same pass unobserved: {:.1f} ms, median of {})\n", r.plain_ms, r.runs);
  s += "\ntop-level operators (called from a stage or the model), by time:\n" + head;
  for (size_t i = 0; i < r.ops.size() && i < 15; ++i)
    s += row(r.ops[i].name, r.ops[i].ms, r.ops[i].gflop, r.ops[i].calls);
  return s;
}

}  // namespace rim::bench
