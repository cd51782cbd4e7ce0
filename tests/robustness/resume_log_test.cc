// Issue 30, item 2 (logs on resume): a run killed after its checkpoint at step S and resumed
// drops what it logged after S (and a line the kill cut short) before appending, so its JSON-lines
// log (stage1/stage2/pretrain, teacher, distill: one writer, train/common.h JsonlLog) holds every
// step once, as an uninterrupted run's does.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "data/core/fs.h"
#include "tests/test_util.h"
#include "tests/train/retriever_fixtures.h"
#include "train/common.h"
#include "train/retriever.h"

namespace rim::train {
namespace {
namespace fs = std::filesystem;

std::vector<nlohmann::json> ReadLog(const std::string& path) {
  std::vector<nlohmann::json> out;
  std::istringstream in(ReadFileToString(path));
  for (std::string line; std::getline(in, line);) out.push_back(nlohmann::json::parse(line));
  return out;
}

TEST(ResumedLog, DropsWhatWasLoggedAfterTheCheckpointAndACutLine) {
  const std::string dir = test::MakeTempDir("jsonl-resume");
  const std::string path = dir + "/teacher_log.jsonl";
  WriteFileAtomic(path,
                  "{\"step\":0,\"validation\":{}}\n{\"step\":1,\"loss\":1}\n{\"step\":2,\"loss\":2}"
                  "\n{\"step\":3,\"loss\":3}\n{\"step\":4,\"lo");
  {
    JsonlLog log(path, 2);  // resumed from the checkpoint at step 2
    EXPECT_TRUE(log.Has(0, "validation"));
    EXPECT_TRUE(log.Has(2, "loss"));
    EXPECT_FALSE(log.Has(3, "loss"));
    log.Write({{"step", 3}, {"loss", 30}});
    EXPECT_TRUE(log.Has(3, "loss"));
  }
  const auto lines = ReadLog(path);
  ASSERT_EQ(lines.size(), 4u);
  for (int i = 0; i < 4; ++i) EXPECT_EQ(lines[size_t(i)]["step"].get<int>(), i);
  EXPECT_EQ(lines[3]["loss"].get<int>(), 30);  // the resumed run's step 3, not the killed one's
  fs::remove_all(dir);
}

TEST(ResumedLog, AKilledAndResumedStage1LogsEveryStepOnce) {
  const std::string dir = test::MakeTempDir("stage1-log-resume");
  auto places = test::MakeSyntheticPlaces(dir, 8, 3, 7);
  Stage1Options o = test::TinyStage1Options();
  o.out_dir = dir + "/run";
  fs::create_directories(o.out_dir);
  o.checkpoint_every = 1;
  o.epochs = 2;
  o.max_steps = 2;  // checkpoint at step 2, then "killed"
  {
    torch::manual_seed(3);
    nets::VprModel m(nets::VprModelConfig::Tiny());
    TrainStage1(m, places, {}, o, nullptr);
  }
  const std::string log = o.out_dir + "/" + o.stage + "_log.jsonl";
  ASSERT_EQ(ReadLog(log).size(), 2u);
  {  // what a kill during step 3, after its log line and before its checkpoint, leaves
    std::ofstream(log, std::ios::app) << "{\"stage\":\"stage1\",\"step\":3,\"loss\":9}\n{\"sta";
  }
  o.max_steps = 0;
  torch::manual_seed(3);
  nets::VprModel m(nets::VprModelConfig::Tiny());
  const TrainReport r = TrainStage1(m, places, {}, o, nullptr);
  EXPECT_EQ(r.resumed_from, 2);
  ASSERT_GT(r.steps, 3);
  std::map<int64_t, int> seen;
  for (const auto& j : ReadLog(log)) {
    ASSERT_TRUE(j.contains("loss")) << j.dump();
    ++seen[j["step"].get<int64_t>()];
  }
  ASSERT_EQ(int64_t(seen.size()), r.steps);
  for (int64_t s = 1; s <= r.steps; ++s) EXPECT_EQ(seen[s], 1) << "step " << s;
  fs::remove_all(dir);
}

}  // namespace
}  // namespace rim::train
