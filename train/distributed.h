// Data parallel training over processes or machines through torch.distributed's c10d (Gloo on the
// CPU; NCCL when the LibTorch build has it and RIM_WITH_NCCL is set at configure time).
//
// The environment is the usual one of torchrun: RANK, WORLD_SIZE, MASTER_ADDR, MASTER_PORT (and
// optionally RIM_DIST_BACKEND=gloo|nccl, RIM_DIST_TIMEOUT_S). Without WORLD_SIZE (or with 1) every
// call is a no-op and training runs as a single process.
//
// How a step is split (exact, not an approximation): each rank computes the descriptors of its
// share of the global batch, the descriptors are all-gathered in rank order so every rank
// evaluates the loss of the WHOLE batch (the multi-similarity loss and its miner need every pair,
// the self-distillation and triplet terms are batch means), and gradients flow only through each
// rank's own slice. Summing the gradients over ranks then gives exactly the gradient of the
// combined batch, so N ranks train the same parameters as one rank on the combined batch (up to
// float summation order). Parameters are broadcast from rank 0 at the start; only rank 0 writes
// checkpoints, logs and the final model.
#pragma once

#include <ATen/Tensor.h>
#include <c10/core/Device.h>

#include <chrono>
#include <memory>
#include <string>
#include <vector>

namespace rim::train {

struct DistributedOptions {
  int rank = 0;
  int world_size = 1;
  std::string master_addr = "127.0.0.1";
  int master_port = 29500;
  std::string backend = "gloo";  // gloo | nccl
  std::chrono::seconds timeout{300};
  void Check() const;
};

// Reads RANK, WORLD_SIZE, MASTER_ADDR, MASTER_PORT, RIM_DIST_BACKEND, RIM_DIST_TIMEOUT_S; clear
// errors for malformed or inconsistent values (rank outside [0, world), port outside 1..65535).
DistributedOptions DistributedOptionsFromEnvironment();

class ProcessGroupHandle;

class DataParallel {
 public:
  // A single-process group (world 1): every operation is the identity.
  DataParallel();
  // Joins the group: rank 0 hosts the TCP store at master_addr:master_port, all ranks rendezvous
  // there (waits up to the timeout for the others, then fails naming who is missing).
  explicit DataParallel(const DistributedOptions& options);
  ~DataParallel();
  DataParallel(const DataParallel&) = delete;
  DataParallel& operator=(const DataParallel&) = delete;

  int rank() const { return options_.rank; }
  int world_size() const { return options_.world_size; }
  bool active() const { return options_.world_size > 1; }
  bool is_main() const { return options_.rank == 0; }

  // The [begin, end) share of `n` items that this rank takes (contiguous, rank order; the first
  // n % world ranks take one more).
  std::pair<int64_t, int64_t> Share(int64_t n) const;
  // Concatenation along dim 0 of every rank's `local` (rank order). Gradients flow into `local`
  // only (the other ranks' slices are constants here; their own ranks back-propagate them).
  // Ranks may hold different numbers of rows; the trailing dims must agree.
  at::Tensor AllGather(const at::Tensor& local);
  // Sums each gradient over ranks in place (an undefined gradient counts as zero).
  void AllReduceGradients(const std::vector<at::Tensor>& parameters);
  // Sum of a scalar over ranks.
  double AllReduceSum(double value);
  // Copies rank 0's values into every rank's tensors (parameters and buffers at the start).
  void Broadcast(const std::vector<at::Tensor>& tensors);
  void Barrier();

 private:
  DistributedOptions options_;
  std::unique_ptr<ProcessGroupHandle> group_;
};

}  // namespace rim::train
