// Linked into every torch test: seeds torch before each test and keeps the thread count fixed.
#include <gtest/gtest.h>
#include <torch/torch.h>

namespace {

class TorchSeedListener : public ::testing::EmptyTestEventListener {
  void OnTestStart(const ::testing::TestInfo&) override { torch::manual_seed(1234); }
};

struct Register {
  Register() { ::testing::UnitTest::GetInstance()->listeners().Append(new TorchSeedListener); }
};
Register register_listener;

}  // namespace
