#include "train/distributed.h"

#ifndef USE_C10D_GLOO
#define USE_C10D_GLOO
#endif
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#ifdef RIM_WITH_NCCL
#include <torch/csrc/distributed/c10d/ProcessGroupNCCL.hpp>
#endif
#include <torch/torch.h>

#include <cstdlib>
#include <limits>

#include "data/core/check.h"

namespace rim::train {
namespace {

std::string Env(const char* name) {
  const char* v = std::getenv(name);
  return v ? std::string(v) : std::string();
}

int64_t ParseInt(const std::string& text, const char* name) {
  size_t used = 0;
  int64_t v = 0;
  try {
    v = std::stoll(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  RIM_CHECK(used == text.size() && !text.empty())
      << "environment " << name << "='" << text << "' is not an integer";
  return v;
}

}  // namespace

class ProcessGroupHandle {
 public:
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::ProcessGroup> group;
  bool gloo = true;
};

void DistributedOptions::Check() const {
  RIM_CHECK_GE(world_size, 1) << "WORLD_SIZE must be >= 1";
  RIM_CHECK(rank >= 0 && rank < world_size)
      << "RANK " << rank << " is outside [0, WORLD_SIZE=" << world_size << ")";
  RIM_CHECK(master_port >= 1 && master_port <= 65535)
      << "MASTER_PORT " << master_port << " is outside 1..65535";
  RIM_CHECK(!master_addr.empty()) << "MASTER_ADDR is empty";
  RIM_CHECK(backend == "gloo" || backend == "nccl")
      << "distributed backend '" << backend << "' is not one of gloo, nccl";
#ifndef RIM_WITH_NCCL
  RIM_CHECK(backend != "nccl")
      << "this build has no NCCL process group (configure with -DRIM_WITH_NCCL=ON "
      << "against a CUDA LibTorch built with NCCL); use the gloo backend";
#endif
  RIM_CHECK_GT(timeout.count(), 0) << "distributed timeout must be positive";
}

DistributedOptions DistributedOptionsFromEnvironment() {
  DistributedOptions o;
  const std::string world = Env("WORLD_SIZE");
  if (world.empty()) return o;
  o.world_size = int(ParseInt(world, "WORLD_SIZE"));
  const std::string rank = Env("RANK");
  RIM_CHECK(!rank.empty() || o.world_size == 1)
      << "WORLD_SIZE=" << world << " is set but RANK is not";
  if (!rank.empty()) o.rank = int(ParseInt(rank, "RANK"));
  if (!Env("MASTER_ADDR").empty()) o.master_addr = Env("MASTER_ADDR");
  if (!Env("MASTER_PORT").empty()) o.master_port = int(ParseInt(Env("MASTER_PORT"), "MASTER_PORT"));
  if (!Env("RIM_DIST_BACKEND").empty()) o.backend = Env("RIM_DIST_BACKEND");
  if (!Env("RIM_DIST_TIMEOUT_S").empty())
    o.timeout = std::chrono::seconds(ParseInt(Env("RIM_DIST_TIMEOUT_S"), "RIM_DIST_TIMEOUT_S"));
  o.Check();
  return o;
}

DataParallel::DataParallel() = default;

DataParallel::DataParallel(const DistributedOptions& options) : options_(options) {
  options_.Check();
  if (options_.world_size == 1) return;
  group_ = std::make_unique<ProcessGroupHandle>();
  try {
    c10d::TCPStoreOptions so;
    so.port = uint16_t(options_.master_port);
    so.isServer = options_.rank == 0;
    so.numWorkers = size_t(options_.world_size);
    so.waitWorkers = true;
    so.timeout = std::chrono::duration_cast<std::chrono::milliseconds>(options_.timeout);
    group_->store = c10::make_intrusive<c10d::TCPStore>(options_.master_addr, so);
    if (options_.backend == "gloo") {
      auto go = c10d::ProcessGroupGloo::Options::create(
          std::chrono::duration_cast<std::chrono::milliseconds>(options_.timeout));
      go->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname(options_.master_addr));
      go->threads = 2;
      group_->group = c10::make_intrusive<c10d::ProcessGroupGloo>(group_->store, options_.rank,
                                                                  options_.world_size, go);
    } else {
#ifdef RIM_WITH_NCCL
      group_->gloo = false;
      group_->group = c10::make_intrusive<c10d::ProcessGroupNCCL>(group_->store, options_.rank,
                                                                  options_.world_size);
#endif
    }
  } catch (const rim::Error&) {
    throw;
  } catch (const std::exception& e) {
    RIM_FAIL() << "rank " << options_.rank << " of " << options_.world_size
               << " could not join the " << options_.backend << " group at " << options_.master_addr
               << ":" << options_.master_port << ": " << e.what();
  }
}

DataParallel::~DataParallel() = default;

std::pair<int64_t, int64_t> DataParallel::Share(int64_t n) const {
  const int64_t w = options_.world_size, r = options_.rank;
  const int64_t base = n / w, extra = n % w;
  const int64_t begin = r * base + std::min(r, extra);
  return {begin, begin + base + (r < extra ? 1 : 0)};
}

namespace {
// Gloo communicates host tensors; NCCL device tensors.
at::Tensor ToWire(const at::Tensor& t, bool gloo) {
  return (gloo ? t.to(torch::kCPU) : t).contiguous();
}
}  // namespace

at::Tensor DataParallel::AllGather(const at::Tensor& local) {
  if (!active()) return local;
  RIM_CHECK_GE(local.dim(), 1) << "AllGather needs at least one dimension";
  const bool gloo = group_->gloo;
  // Row counts first: ranks may hold different shares.
  std::vector<at::Tensor> count_in{ToWire(torch::full({1}, local.size(0), torch::kInt64), gloo)};
  std::vector<std::vector<at::Tensor>> count_out(1);
  for (int r = 0; r < world_size(); ++r) count_out[0].push_back(torch::empty_like(count_in[0]));
  group_->group->allgather(count_out, count_in)->wait();
  int64_t max_rows = 0;
  std::vector<int64_t> rows;
  for (auto& c : count_out[0]) {
    rows.push_back(c.item<int64_t>());
    max_rows = std::max(max_rows, rows.back());
  }
  at::Tensor detached = local.detach();
  if (local.size(0) < max_rows) {
    auto pad_shape = local.sizes().vec();
    pad_shape[0] = max_rows - local.size(0);
    detached = torch::cat({detached, torch::zeros(pad_shape, local.options())});
  }
  std::vector<at::Tensor> in{ToWire(detached, gloo)};
  std::vector<std::vector<at::Tensor>> out(1);
  for (int r = 0; r < world_size(); ++r) out[0].push_back(torch::empty_like(in[0]));
  group_->group->allgather(out, in)->wait();
  std::vector<at::Tensor> parts;
  for (int r = 0; r < world_size(); ++r) {
    if (r == rank()) {
      parts.push_back(local);  // keeps the autograd graph of this rank's slice
    } else {
      parts.push_back(out[0][size_t(r)].narrow(0, 0, rows[size_t(r)]).to(local.device()));
    }
  }
  return torch::cat(parts);
}

void DataParallel::AllReduceGradients(const std::vector<at::Tensor>& parameters) {
  if (!active()) return;
  // One flat buffer: a single collective per step whatever the number of parameters.
  std::vector<at::Tensor> grads;
  for (const auto& p : parameters) {
    at::Tensor g = p.grad();
    grads.push_back(g.defined() ? g.reshape({-1}) : torch::zeros({p.numel()}, p.options()));
  }
  if (grads.empty()) return;
  std::vector<at::Tensor> flat{ToWire(torch::cat(grads), group_->gloo)};
  group_->group->allreduce(flat)->wait();
  int64_t offset = 0;
  for (const auto& p : parameters) {
    at::Tensor summed = flat[0].narrow(0, offset, p.numel()).view(p.sizes()).to(p.device());
    offset += p.numel();
    if (p.grad().defined()) {
      p.mutable_grad().copy_(summed);
    } else {
      p.mutable_grad() = summed.clone();
    }
  }
}

double DataParallel::AllReduceSum(double value) {
  if (!active()) return value;
  std::vector<at::Tensor> t{ToWire(torch::full({1}, value, torch::kFloat64), group_->gloo)};
  group_->group->allreduce(t)->wait();
  return t[0].item<double>();
}

void DataParallel::Broadcast(const std::vector<at::Tensor>& tensors) {
  if (!active()) return;
  torch::NoGradGuard no_grad;
  for (const auto& t : tensors) {
    std::vector<at::Tensor> wire{ToWire(t.detach(), group_->gloo)};
    group_->group->broadcast(wire)->wait();
    at::Tensor dst = t.detach();
    dst.copy_(wire[0]);
  }
}

void DataParallel::Barrier() {
  if (!active()) return;
  group_->group->barrier()->wait();
}

}  // namespace rim::train
