// Issue 30, second round, on the data side (torch-free): each case is an input, the words of the
// refusal (or the right result), and nothing written.
//   - item 2: rim import-queries holds the output lock; a run that failed before its first
//     checkpoint (run.json and at most a log) does not block a corrected retry
//   - item 3: pairs.csv paths inside a database or query set, image / coordinate-map columns not
//     swapped, no self-pairs nor duplicated rows; import-queries refuses duplicate ids, escaping
//     image paths and impossible positions (lat 91, altitude -7e6, 1e400); rim queries --num
//     bounded
//   - item 4: the right row numbers after blank lines (CsvTable::Where), a folder given as a CSV,
//     a zero-byte image named, errors on stderr with exit status 1 (data/core/run_main.h), a human
//     message for an allocation failure
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include <filesystem>
#include <new>
#include <stdexcept>
#include <string>
#include <vector>

#include "data/core/run_main.h"
#include "data/commands.h"
#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/image_file.h"
#include "data/core/lock.h"
#include "data/core/run_manifest.h"
#include "data/db/csv.h"
#include "data/db/database.h"
#include "data/dbbuild/flight.h"
#include "data/db/pairs.h"
#include "data/db/queries.h"
#include "data/geo/attitude.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"

namespace rim {
namespace {
namespace fs = std::filesystem;

using test::ErrorOf;

#define EXPECT_HAS(text, words) \
  EXPECT_NE((text).find(words), std::string::npos) << "message: " << (text)

void Write(const std::string& path, const std::string& text) {
  fs::create_directories(fs::path(path).parent_path());
  WriteFileAtomic(path, text);
}

// ---- item 4: row numbers, folders, empty images, stderr ----

TEST(SecondRoundMessages, RowNumbersCountBlankLines) {
  const std::string dir = test::MakeTempDir("round2-rows");
  // Line 4 is the bad one; the blank line 3 used to make it "row 3".
  Write(dir + "/t.csv", "a,b\n1,2\n\n3,x\n");
  const CsvTable t = CsvTable::Read(dir + "/t.csv");
  ASSERT_EQ(t.rows(), 2u);
  EXPECT_EQ(t.Line(0), 2u);
  EXPECT_EQ(t.Line(1), 4u);
  EXPECT_HAS(ErrorOf([&] { t.GetDouble(1, "b"); }), "t.csv' row 4: column 'b' is not a number");

  Write(
      dir + "/q/queries.csv",
      "id,image,width,height,fx,fy,cx,cy\nq0,a.jpg,64,48,50,50,32,24\n\n\nq0,b.jpg,64,48,50,50,32,"
      "24\n");
  const std::string e = ErrorOf([&] { ReadQueriesCsv(dir + "/q/queries.csv"); });
  EXPECT_HAS(e, "queries.csv' row 5: query id q0 already appears in row 2");

  Write(dir + "/dji.csv",
        "image,lat,lon,alt,yaw,pitch,roll,width,height,hfov_deg\n"
        "a.jpg,46.5,6.5,600,0,-90,0,64,48,60\n\n"
        "b.jpg,96.5,6.5,600,0,-90,0,64,48,60\n");
  EXPECT_HAS(ErrorOf([&] { ImportDjiCsv(dir + "/dji.csv", std::nullopt, 0.0); }),
             "dji.csv' row 4 (image b.jpg): lat 96.5 is outside [-90, 90] degrees");
  fs::remove_all(dir);
}

TEST(SecondRoundMessages, AFolderGivenAsACsvFileIsNamed) {
  const std::string dir = test::MakeTempDir("round2-folder");
  EXPECT_HAS(ErrorOf([&] { CsvTable::Read(dir); }), "'" + dir + "' is a folder, not a CSV file");
  EXPECT_HAS(ErrorOf([&] { ReadPairsCsv(dir); }), "is a folder, not a CSV file");
  fs::remove_all(dir);
}

TEST(SecondRoundMessages, AZeroByteImageIsNamed) {
  const std::string dir = test::MakeTempDir("round2-empty-image");
  Write(dir + "/empty.jpg", "");
  EXPECT_HAS(ErrorOf([&] { ProbeImageFile(dir + "/empty.jpg"); }),
             "image '" + dir + "/empty.jpg' is empty (0 bytes)");
  fs::remove_all(dir);
}

TEST(SecondRoundMessages, ErrorsGoToStderrWithExitStatusOne) {
  CLI::App app;
  GlobalOptions global;
  app.add_subcommand("fail", "fails")->callback([] { RIM_FAIL() << "the thing is wrong"; });
  std::string argv0 = "rim", argv1 = "fail";
  char* argv[] = {argv0.data(), argv1.data()};
  testing::internal::CaptureStdout();
  testing::internal::CaptureStderr();
  const int status = RunMain(app, global, 2, argv);
  const std::string out = testing::internal::GetCapturedStdout();
  const std::string err = testing::internal::GetCapturedStderr();
  EXPECT_EQ(status, 1);
  EXPECT_EQ(err.rfind("error: ", 0), 0u) << err;
  EXPECT_HAS(err, "the thing is wrong");
  EXPECT_EQ(out.find("the thing is wrong"), std::string::npos) << out;
}

TEST(SecondRoundMessages, AllocationFailuresGetAHumanMessage) {
  for (const bool torch_style : {false, true}) {
    CLI::App app;
    GlobalOptions global;
    app.add_subcommand("alloc", "fails to allocate")->callback([torch_style] {
      if (torch_style)
        throw std::runtime_error(
            "[enforce fail at alloc_cpu.cpp:75] DefaultCPUAllocator: can't allocate memory: you "
            "tried to allocate 1234567890123 bytes");
      throw std::bad_alloc();
    });
    std::string argv0 = "rim", argv1 = "alloc";
    char* argv[] = {argv0.data(), argv1.data()};
    testing::internal::CaptureStderr();
    const int status = RunMain(app, global, 2, argv);
    const std::string err = testing::internal::GetCapturedStderr();
    EXPECT_EQ(status, 1);
    EXPECT_HAS(err, "error: out of memory (is a --batch, --size or count too large");
    if (torch_style) {
      EXPECT_HAS(err, "1234567890123 bytes");
    }
  }
}

// ---- item 3: pairs files ----

// A database folder with views.csv (its contents do not matter to the pairs reader) and a pairs
// file beside it.
std::string PairsFixture(const std::string& dir) {
  Write(dir + "/db/views.csv", "id,image\n");
  return dir + "/pairs.csv";
}

std::string PairsLine(const std::string& a, const std::string& b) {
  return a + ",db/images/" + a + ".png,db/coords/" + a + ".rcm," + b + ",db/images/" + b +
         ".png,db/coords/" + b + ".rcm,0.5,0.5,0.6,10,20\n";
}

const char* kPairsHeader =
    "id_a,image_a,coords_a,id_b,image_b,coords_b,overlap,overlap_ab,overlap_ba,angle_deg,"
    "distance_m\n";

TEST(SecondRoundPairs, PathsStayInsideADatabaseOrQuerySet) {
  const std::string dir = test::MakeTempDir("round2-pairs");
  const std::string pairs = PairsFixture(dir);
  Write(pairs, std::string(kPairsHeader) + PairsLine("v0", "v1"));
  ASSERT_EQ(ReadPairsCsv(pairs).size(), 1u);
  Write(pairs, std::string(kPairsHeader) +
                   "v0,../../etc/passwd,db/coords/v0.rcm,v1,db/images/v1.png,db/coords/v1.rcm,"
                   "0.5,0.5,0.6,10,20\n");
  std::string e = ErrorOf([&] { ReadPairsCsv(pairs); });
  EXPECT_HAS(e, "pairs.csv' row 2: image_a '../../etc/passwd' is not inside a reference database");
  Write(pairs, std::string(kPairsHeader) +
                   "v0,/etc/passwd,db/coords/v0.rcm,v1,db/images/v1.png,db/coords/v1.rcm,"
                   "0.5,0.5,0.6,10,20\n");
  EXPECT_HAS(ErrorOf([&] { ReadPairsCsv(pairs); }), "image_a '/etc/passwd' is not inside");
  fs::remove_all(dir);
}

TEST(SecondRoundPairs, SwappedColumnsSelfPairsAndDuplicatedRowsAreRefused) {
  const std::string dir = test::MakeTempDir("round2-pairs-rows");
  const std::string pairs = PairsFixture(dir);
  Write(pairs, std::string(kPairsHeader) +
                   "v0,db/coords/v0.rcm,db/images/v0.png,v1,db/images/v1.png,db/coords/v1.rcm,"
                   "0.5,0.5,0.6,10,20\n");
  EXPECT_HAS(ErrorOf([&] { ReadPairsCsv(pairs); }),
             "row 2: image_a 'db/coords/v0.rcm' is a coordinate map (.rcm), not an image");
  Write(pairs, std::string(kPairsHeader) + PairsLine("v0", "v0"));
  EXPECT_HAS(ErrorOf([&] { ReadPairsCsv(pairs); }), "row 2: pairs view v0 with itself");
  Write(pairs, std::string(kPairsHeader) + PairsLine("v0", "v1") + "\n" + PairsLine("v1", "v2") +
                   PairsLine("v0", "v1"));
  EXPECT_HAS(ErrorOf([&] { ReadPairsCsv(pairs); }),
             "row 5: the pair v0 - v1 is already row 2 (a duplicated row)");
  fs::remove_all(dir);
}

// ---- item 3: import-queries ----

const char* kDjiHeader = "image,lat,lon,alt,yaw,pitch,roll,width,height,hfov_deg\n";

TEST(SecondRoundImport, DjiRowsWithImpossiblePositionsOrDuplicateIdsAreRefused) {
  const std::string dir = test::MakeTempDir("round2-dji");
  const std::string csv = dir + "/flight.csv", out = dir + "/queries.csv";
  const std::string ok = "a.jpg,46.5,6.5,600,0,-90,0,64,48,60\n";
  const std::pair<std::string, std::string> cases[] = {
      {"b.jpg,46.5,6.5,-7000000,0,-90,0,64,48,60\n",
       "row 3 (image b.jpg): altitude -7e+06 m (alt + --alt-offset) is impossible"},
      {"b.jpg,46.5,186.5,600,0,-90,0,64,48,60\n", "lon 186.5 is outside [-180, 180]"},
      {"b.jpg,1e400,6.5,600,0,-90,0,64,48,60\n",
       "row 3 (image b.jpg): lat '1e400' is not a finite"},
      {"sub/a.png,46.5,6.5,600,0,-90,0,64,48,60\n",
       "row 3 (image sub/a.png): id 'a' (the file name's stem) is already the id of row 2 (a.jpg)"},
      {"../../etc/passwd,46.5,6.5,600,0,-90,0,64,48,60\n",
       "row 3: image path '../../etc/passwd' leaves the manifest's folder"},
      {"/etc/passwd,46.5,6.5,600,0,-90,0,64,48,60\n", "image path '/etc/passwd' is absolute"}};
  for (const auto& [row, words] : cases) {
    Write(csv, std::string(kDjiHeader) + ok + row);
    const std::string e =
        test::CommandError(&AddDataCommands, {"import-queries", "--dji", csv, "--out", out});
    EXPECT_HAS(e, words);
    EXPECT_FALSE(fs::exists(out)) << row;
  }
  Write(csv, std::string(kDjiHeader) + ok);
  EXPECT_EQ(test::CommandError(&AddDataCommands, {"import-queries", "--dji", csv, "--out", out}),
            "");
  EXPECT_EQ(ReadQueriesCsv(out).size(), 1u);
  fs::remove_all(dir);
}

TEST(SecondRoundImport, ImportedRowsAreCheckedBeforeTheyAreWritten) {
  const PinholeCamera cam = PinholeCamera::FromFocal(64, 48, 50);
  const QueryRow a{"a", "images/a.jpg", cam, EcefFromCamPose({46.5, 6.5, 600}, {0, -90, 0})};
  QueryRow deep = a;
  deep.id = "deep";
  deep.ecef_from_cam = EcefFromCamPose({46.5, 6.5, -7e6}, {0, -90, 0});
  EXPECT_HAS(ErrorOf([&] {
               CheckImportedQueries({a, deep}, "'photos'");
             }),
             "'photos': query 2 (images/a.jpg): ellipsoidal height");
  EXPECT_EQ(ErrorOf([&] { CheckImportedQueries({a, deep}, "'x'", /*check_heights=*/false); }), "");
  EXPECT_HAS(ErrorOf([&] {
               CheckImportedQueries({a, a}, "'photos'");
             }),
             "id 'a' is already the id of query 1");
  QueryRow escaping = a;
  escaping.id = "b";
  escaping.image = "../b.jpg";
  EXPECT_HAS(ErrorOf([&] {
               CheckImportedQueries({a, escaping}, "'photos'");
             }),
             "leaves the manifest's folder");
  EXPECT_EQ(ErrorOf([&] { CheckImportedQueries({a}, "'photos'"); }), "");
}

TEST(SecondRoundImport, ImportQueriesHoldsTheOutputLock) {
  const std::string dir = test::MakeTempDir("round2-import-lock");
  const std::string csv = dir + "/flight.csv", out = dir + "/queries.csv";
  Write(csv, std::string(kDjiHeader) + "a.jpg,46.5,6.5,600,0,-90,0,64,48,60\n");
  const OutputLock other = OutputLock::File(out, "rim import-queries");
  EXPECT_HAS(test::CommandError(&AddDataCommands, {"import-queries", "--dji", csv, "--out", out}),
             "'" + out + "' is in use by");
  EXPECT_FALSE(fs::exists(out));
  fs::remove_all(dir);
}

TEST(SecondRoundImport, AMissingInputFolderIsNotMadeByTheLock) {
  const std::string dir = test::MakeTempDir("round2-import-missing");
  for (const std::vector<std::string>& args :
       {std::vector<std::string>{"import-queries", "--photos", dir + "/missing"},
        std::vector<std::string>{"import-queries", "--dji", dir + "/missing/f.csv"},
        std::vector<std::string>{"import-queries", "--crossloc", dir + "/missing"}}) {
    EXPECT_NE(test::CommandError(&AddDataCommands, args), "") << args[1];
    EXPECT_FALSE(fs::exists(dir + "/missing")) << args[1];
  }
  fs::remove_all(dir);
}

TEST(SecondRoundImport, FlightImageCountIsBounded) {
  FlightOptions o;
  o.num_images = 2000000000;
  EXPECT_HAS(ErrorOf([&] { o.Check(); }), "--num (images of the flight) is at most 100000");
  o.num_images = 0;
  EXPECT_HAS(ErrorOf([&] { o.Check(); }), "--num (images of the flight) must be positive");
  o.num_images = 40;
  EXPECT_EQ(ErrorOf([&] { o.Check(); }), "");
}

// ---- item 2: a run that failed before its first checkpoint ----

TEST(SecondRoundRuns, ARunWithoutACheckpointDoesNotBlockACorrectedRetry) {
  const std::string dir = test::MakeTempDir("round2-run");
  const std::vector<std::string> outputs = {"last.safetensors", "teacher_log.jsonl",
                                            "descriptor.safetensors"};
  const nlohmann::json first = {{"lr", 1e-4}}, retry = {{"lr", 1e-3}};
  ASSERT_EQ(PrepareRun(dir, {"rim train teacher", first, {}}, false, outputs), RunStart::kFresh);
  // It failed on its inputs after its first log line, before any checkpoint.
  Write(dir + "/teacher_log.jsonl", "{\"step\":0,\"validation\":{}}\n");
  EXPECT_EQ(PrepareRun(dir, {"rim train teacher", retry, {}}, false, outputs), RunStart::kFresh);
  EXPECT_FALSE(fs::exists(dir + "/teacher_log.jsonl"));
  EXPECT_EQ(nlohmann::json::parse(ReadFileToString(dir + "/run.json"))["options"]["lr"], 1e-3);
  // With a checkpoint, another request is still refused.
  Write(dir + "/last.safetensors", "checkpoint");
  EXPECT_HAS(ErrorOf([&] {
               PrepareRun(dir, {"rim train teacher", first, {}}, false, outputs);
             }),
             "cannot resume");
  fs::remove_all(dir);
}

}  // namespace
}  // namespace rim
