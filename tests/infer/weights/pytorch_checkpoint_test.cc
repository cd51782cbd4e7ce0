#include "infer/weights/pytorch_checkpoint.h"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "infer/weights/load.h"
#include "infer/weights/safetensors.h"
#include "tests/infer/weights/torch_file_builder.h"
#include "tests/test_util.h"

namespace rim::weights {
namespace {

namespace fs = std::filesystem;
using test::MakeTorchFile;
using test::PickleWriter;
using test::RawBytes;

std::string CasesDir() { return test::ReferenceDir() + "/cases"; }

// Expects `f` to throw rim::Error whose message contains `needle`.
template <typename F>
void ExpectError(F&& f, const std::string& needle) {
  try {
    f();
    ADD_FAILURE() << "no error; expected one containing '" << needle << "'";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

// A state dict {names[i]: tensors[i]} with the _metadata attribute torch writes.
std::string StateDictPickle(const std::vector<std::pair<std::string, PickleWriter>>& items) {
  PickleWriter p;
  p.Proto().OrderedDict().Put(0).Mark();
  for (const auto& [name, tensor] : items) p.Str(name).Raw(tensor.bytes());
  p.SetItems();
  p.EmptyDict().Str("_metadata").OrderedDict().Str("").EmptyDict().Str("version").Int(1);
  p.SetItem().SetItem().SetItem().Build().Stop();
  return p.bytes();
}

PickleWriter TensorOp(const std::string& type, const std::string& key, int64_t numel,
                      int64_t offset, std::vector<int64_t> sizes, std::vector<int64_t> strides) {
  PickleWriter p;
  p.Tensor(type, key, numel, offset, sizes, strides);
  return p;
}

TEST(PytorchCheckpoint, ReadsAStateDictWithMetadata) {
  const std::vector<float> w = {1.5f, -2.f, 3.25f, 4.f, 5.f, 6.f};
  const std::vector<int64_t> n = {7};
  const std::string pkl = StateDictPickle({
      {"layer.weight", TensorOp("FloatStorage", "0", 6, 0, {2, 3}, {3, 1})},
      {"bn.num_batches_tracked", TensorOp("LongStorage", "1", 1, 0, {}, {})},
  });
  TensorMap m = ParseTorchCheckpoint(
      MakeTorchFile(pkl, {{"0", RawBytes(w)}, {"1", RawBytes(n)}}, "my_weights"), "mem");
  ASSERT_EQ(m.Names(), (std::vector<std::string>{"layer.weight", "bn.num_batches_tracked"}));
  EXPECT_TRUE(torch::equal(m.At("layer.weight"),
                           torch::tensor({1.5f, -2.f, 3.25f, 4.f, 5.f, 6.f}).view({2, 3})));
  EXPECT_EQ(m.At("bn.num_batches_tracked").scalar_type(), torch::kLong);
  EXPECT_EQ(m.At("bn.num_batches_tracked").dim(), 0);
  EXPECT_EQ(m.At("bn.num_batches_tracked").item<int64_t>(), 7);
}

TEST(PytorchCheckpoint, ViewsWithOffsetsAndStridesShareTheirStorage) {
  std::vector<float> s(12);
  for (int i = 0; i < 12; ++i) s[size_t(i)] = float(i);
  // a: the whole storage as 3x4; b: a transposed 2x2 window starting at element 5; c: row 2.
  const std::string pkl = StateDictPickle({
      {"a", TensorOp("FloatStorage", "0", 12, 0, {3, 4}, {4, 1})},
      {"b", TensorOp("FloatStorage", "0", 12, 5, {2, 2}, {1, 4})},
      {"c", TensorOp("FloatStorage", "0", 12, 8, {4}, {1})},
  });
  TensorMap m = ParseTorchCheckpoint(MakeTorchFile(pkl, {{"0", RawBytes(s)}}), "mem");
  EXPECT_TRUE(torch::equal(m.At("b"), torch::tensor({5.f, 9.f, 6.f, 10.f}).view({2, 2})));
  EXPECT_TRUE(torch::equal(m.At("c"), torch::tensor({8.f, 9.f, 10.f, 11.f})));
  EXPECT_EQ(m.At("b").stride(0), 1);
  EXPECT_EQ(m.At("b").stride(1), 4);
  EXPECT_TRUE(m.At("a").is_alias_of(m.At("b")));
  EXPECT_TRUE(m.At("a").is_alias_of(m.At("c")));
  m.At("a").view(-1)[9] = 100.f;  // shared like torch.load shares them
  EXPECT_EQ(m.At("b")[0][1].item<float>(), 100.f);
}

TEST(PytorchCheckpoint, DecodesEveryStorageType) {
  // float16 1.5 = 0x3e00, -2 = 0xc000; bfloat16 1.5 = 0x3fc0, -2 = 0xc000.
  const std::vector<uint16_t> half = {0x3e00, 0xc000};
  const std::vector<uint16_t> bf16 = {0x3fc0, 0xc000};
  const std::vector<double> f64 = {0.1, -1e300};
  const std::vector<int32_t> i32 = {-5, 1 << 30};
  const std::vector<int8_t> i8 = {-3, 4};
  const std::vector<uint8_t> u8 = {200, 1};
  const std::vector<uint8_t> b = {1, 0};
  const std::string pkl = StateDictPickle({
      {"h", TensorOp("HalfStorage", "0", 2, 0, {2}, {1})},
      {"bf", TensorOp("BFloat16Storage", "1", 2, 0, {2}, {1})},
      {"d", TensorOp("DoubleStorage", "2", 2, 0, {2}, {1})},
      {"i", TensorOp("IntStorage", "3", 2, 0, {2}, {1})},
      {"c", TensorOp("CharStorage", "4", 2, 0, {2}, {1})},
      {"u", TensorOp("ByteStorage", "5", 2, 0, {2}, {1})},
      {"b", TensorOp("BoolStorage", "6", 2, 0, {2}, {1})},
  });
  TensorMap m = ParseTorchCheckpoint(MakeTorchFile(pkl, {{"0", RawBytes(half)},
                                                         {"1", RawBytes(bf16)},
                                                         {"2", RawBytes(f64)},
                                                         {"3", RawBytes(i32)},
                                                         {"4", RawBytes(i8)},
                                                         {"5", RawBytes(u8)},
                                                         {"6", RawBytes(b)}}),
                                     "mem");
  EXPECT_EQ(m.At("h").scalar_type(), torch::kHalf);
  EXPECT_TRUE(torch::equal(m.At("h").to(torch::kFloat), torch::tensor({1.5f, -2.f})));
  EXPECT_EQ(m.At("bf").scalar_type(), torch::kBFloat16);
  EXPECT_TRUE(torch::equal(m.At("bf").to(torch::kFloat), torch::tensor({1.5f, -2.f})));
  EXPECT_TRUE(torch::equal(m.At("d"), torch::tensor({0.1, -1e300}, torch::kDouble)));
  EXPECT_TRUE(torch::equal(m.At("i"), torch::tensor({-5, 1 << 30}, torch::kInt)));
  EXPECT_EQ(m.At("c")[0].item<int8_t>(), -3);
  EXPECT_EQ(m.At("u")[0].item<uint8_t>(), 200);
  EXPECT_EQ(m.At("b").scalar_type(), torch::kBool);
  EXPECT_TRUE(m.At("b")[0].item<bool>());
  EXPECT_FALSE(m.At("b")[1].item<bool>());
}

// A Lightning-style file: {"epoch": 3, "state_dict": OrderedDict, "optimizer_states": [...],
// "hyper_parameters": AttributeDict, "args": Namespace, "lr": 0.1, "name": "x"}.
std::string LightningPickle() {
  PickleWriter p;
  p.Proto().EmptyDict().Put(0).Mark();
  p.Str("epoch").Int(3);
  p.Str("global_step").Int(123456789012LL);
  p.Str("state_dict").OrderedDict().Mark();
  p.Str("backbone.w").Tensor("FloatStorage", "0", 2, 0, {2}, {1});
  p.Str("aggregator.dust_bin").Tensor("FloatStorage", "1", 1, 0, {}, {});
  p.SetItems();
  p.Str("optimizer_states").EmptyList().EmptyDict();
  p.Str("state").EmptyDict().Int(0).EmptyDict().Str("exp_avg");
  p.Tensor("FloatStorage", "2", 2, 0, {2}, {1}).SetItem().SetItem().SetItem();
  p.Str("param_groups").EmptyList().EmptyDict().Str("lr").Float(0.1).SetItem().Append();
  p.SetItem().Append();
  p.Str("hyper_parameters")
      .Global("pytorch_lightning.utilities.parsing", "AttributeDict")
      .EmptyTuple()
      .Op(0x81)  // NEWOBJ
      .Str("lr")
      .Float(6e-5)
      .SetItem()
      .EmptyDict()
      .Build();
  p.Str("args").Global("argparse", "Namespace").EmptyTuple().Op(0x81);
  p.EmptyDict().Str("batch").Int(32).SetItem().Build();
  p.Str("device").Global("torch", "device").Str("cuda").Int(0).Op(0x86).Reduce();
  p.Str("size").Global("torch", "Size").Mark().Int(2).Int(3).Tuple().Op(0x85).Reduce();
  p.Str("blob").Global("_codecs", "encode").Str("\xc3\xbf").Str("latin1").Op(0x86).Reduce();
  p.Str("np").Global("numpy.core.multiarray", "scalar").Global("numpy", "dtype");
  p.Str("f8").False().Op(0x88).Op(0x87).Reduce();
  p.Mark().Int(3).Str("<").None().None().None().Int(-1).Int(-1).Int(0).Tuple().Build();
  p.Str("\x01\x02\x03\x04\x05\x06\x07\x08").Op(0x86).Reduce();
  p.SetItems().Stop();
  return p.bytes();
}

TEST(PytorchCheckpoint, NestedTrainingCheckpointKeysAreJoinedWithDots) {
  const std::vector<float> a = {1, 2}, b = {0.5f}, c = {3, 4};
  TensorMap m = ParseTorchCheckpoint(
      MakeTorchFile(LightningPickle(),
                    {{"0", RawBytes(a)}, {"1", RawBytes(b)}, {"2", RawBytes(c)}}),
      "mem");
  EXPECT_EQ(m.Names(),
            (std::vector<std::string>{"state_dict.backbone.w", "state_dict.aggregator.dust_bin",
                                      "optimizer_states.0.state.0.exp_avg"}));
  EXPECT_EQ(m.At("state_dict.aggregator.dust_bin").item<float>(), 0.5f);
}

TEST(PytorchCheckpoint, ParametersAndProtocol4Opcodes) {
  // Protocol 4: FRAME, SHORT_BINUNICODE, MEMOIZE, STACK_GLOBAL; nn.Parameter through
  // _rebuild_parameter and a tensor subclass through _rebuild_from_type_v2.
  auto short_str = [](PickleWriter& p, const std::string& s) {
    p.Op(0x8c).Op(uint8_t(s.size())).Raw(s).Op(0x94);
  };
  PickleWriter q;
  q.Proto(4).Op(0x95).Raw(std::string(8, '\0'));
  short_str(q, "collections");
  short_str(q, "OrderedDict");
  q.Op(0x93).Op(0x94).EmptyTuple().Reduce().Op(0x94).Mark();
  short_str(q, "p");
  q.Global("torch._utils", "_rebuild_parameter");
  q.Tensor("FloatStorage", "0", 3, 1, {2}, {1}).Op(0x88).OrderedDict().Op(0x87).Reduce();
  short_str(q, "q");
  q.Global("torch._tensor", "_rebuild_from_type_v2");
  q.Mark();
  q.Global("torch._utils", "_rebuild_tensor_v2").Global("torch", "Tensor");
  q.Mark().Mark().Str("storage").Global("torch", "FloatStorage").Str("0").Str("cpu").Int(3);
  q.Tuple().Op('Q').Int(2).Mark().Int(1).Tuple().Mark().Int(1).Tuple().False().OrderedDict();
  q.Tuple().EmptyDict().Tuple().Reduce();
  q.SetItems().Stop();
  const std::vector<float> s = {1, 2, 3};
  TensorMap m = ParseTorchCheckpoint(MakeTorchFile(q.bytes(), {{"0", RawBytes(s)}}), "mem");
  ASSERT_EQ(m.Names(), (std::vector<std::string>{"p", "q"}));
  EXPECT_TRUE(torch::equal(m.At("p"), torch::tensor({2.f, 3.f})));
  EXPECT_TRUE(torch::equal(m.At("q"), torch::tensor({3.f})));
}

TEST(PytorchCheckpoint, Zip64RecordsAndUnalignedEntries) {
  const std::vector<float> w = {1, 2, 3};
  const std::string pkl = StateDictPickle({{"w", TensorOp("FloatStorage", "0", 3, 0, {3}, {1})}});
  for (bool zip64 : {false, true}) {
    for (bool align : {false, true}) {
      test::ZipOptions o;
      o.zip64 = zip64;
      o.align = align;
      TensorMap m = ParseTorchCheckpoint(MakeTorchFile(pkl, {{"0", RawBytes(w)}}, "x", o), "mem");
      EXPECT_TRUE(torch::equal(m.At("w"), torch::tensor({1.f, 2.f, 3.f})));
    }
  }
}

TEST(PytorchCheckpoint, RefusesGlobalsThatCouldRunCode) {
  // The classic exploit: os.system("...") through REDUCE.
  PickleWriter p;
  p.Proto().Global("os", "system").Str("touch /tmp/rim_pwned").Op(0x85).Reduce().Stop();
  ExpectError([&] { ParseTorchCheckpoint(MakeTorchFile(p.bytes(), {}), "evil.pth"); },
              "refused pickle global 'os.system'");
  EXPECT_FALSE(fs::exists("/tmp/rim_pwned"));

  PickleWriter q;  // builtins.eval via STACK_GLOBAL, hidden inside a state dict
  q.Proto(4).OrderedDict().Str("w").Str("builtins").Str("eval").Op(0x93);
  q.Str("1").Op(0x85).Reduce().SetItem().Stop();
  ExpectError([&] { ParseTorchCheckpoint(MakeTorchFile(q.bytes(), {}), "evil.pth"); },
              "'builtins.eval'");

  PickleWriter r;  // a global we accept, called in a way it must not be
  r.Proto().Global("torch", "FloatStorage").EmptyTuple().Reduce().Stop();
  ExpectError([&] { ParseTorchCheckpoint(MakeTorchFile(r.bytes(), {}), "x"); }, "cannot be called");

  PickleWriter s;  // protocol-0 INST would call a class: unsupported opcode
  s.Proto().Raw("ios\nsystem\n").Stop();
  ExpectError([&] { ParseTorchCheckpoint(MakeTorchFile(s.bytes(), {}), "x"); },
              "unsupported pickle opcode 0x69");

  PickleWriter t;  // TorchScript archives carry __torch__ classes
  t.Proto().Global("__torch__.model", "Net").EmptyTuple().Op(0x81).Stop();
  ExpectError([&] { ParseTorchCheckpoint(MakeTorchFile(t.bytes(), {}), "x"); },
              "'__torch__.model.Net'");
}

TEST(PytorchCheckpoint, ChecksTensorsAgainstTheirStorage) {
  const std::vector<float> w(6, 1.f);
  auto parse = [&](PickleWriter tensor, int64_t bytes = 24) {
    return ParseTorchCheckpoint(
        MakeTorchFile(StateDictPickle({{"w", tensor}}),
                      {{"0", std::string(reinterpret_cast<const char*>(w.data()), size_t(bytes))}}),
        "bad.pth");
  };
  ExpectError(
      [&] {
        parse(TensorOp("FloatStorage", "0", 6, 0, {2, 4}, {4, 1}));
      },
      "reaches past its storage");
  ExpectError([&] { parse(TensorOp("FloatStorage", "0", 6, 6, {1}, {1})); }, "lies past");
  ExpectError([&] { parse(TensorOp("FloatStorage", "0", 6, 1, {6}, {1})); }, "reaches past");
  ExpectError([&] { parse(TensorOp("FloatStorage", "0", 6, 0, {2}, {-1})); }, "non-negative");
  ExpectError(
      [&] {
        parse(TensorOp("FloatStorage", "0", 6, 0, {1LL << 40, 1LL << 40}, {0, 0}));
      },
      "larger than the file");
  ExpectError([&] { parse(TensorOp("FloatStorage", "0", 7, 0, {6}, {1})); }, "holds 24 bytes");
  ExpectError([&] { parse(TensorOp("FloatStorage", "0", 6, 0, {6}, {1}), 20); }, "holds 20 bytes");
  ExpectError([&] { parse(TensorOp("FloatStorage", "1", 6, 0, {6}, {1})); },
              "storage '1' is missing");
  ExpectError([&] { parse(TensorOp("FloatStorage", "0", 6, 0, {2, 3}, {1})); }, "2 sizes but 1");
  // Stride 0 (an expanded view) stays inside its storage and is fine; so is an empty tensor.
  EXPECT_EQ(parse(TensorOp("FloatStorage", "0", 6, 5, {4, 3}, {0, 0})).At("w").numel(), 12);
  EXPECT_EQ(parse(TensorOp("FloatStorage", "0", 6, 6, {0, 3}, {3, 1})).At("w").numel(), 0);
}

TEST(PytorchCheckpoint, HostileObjectGraphsFailCleanly) {
  // A list that contains itself: walking it must stop, and nothing may leak.
  PickleWriter p;
  p.Proto().EmptyList().Put(0).Get(0).Append().Stop();
  ExpectError([&] { ParseTorchCheckpoint(MakeTorchFile(p.bytes(), {}), "x"); }, "too large");
  // 150 nested lists: deeper than the walk allows.
  PickleWriter n;
  n.Proto();
  for (int i = 0; i < 150; ++i) n.EmptyList();
  for (int i = 0; i < 149; ++i) n.Append();
  n.Stop();
  ExpectError([&] { ParseTorchCheckpoint(MakeTorchFile(n.bytes(), {}), "x"); }, "nested deeper");
  // A DAG of 60 levels, each list holding the previous one twice: 2^60 paths.
  PickleWriter d;
  d.Proto().EmptyList().Put(0);
  for (int i = 1; i < 60; ++i) {
    d.Op('0').EmptyList().Mark().Get(uint8_t(i - 1)).Get(uint8_t(i - 1)).Op('e').Put(uint8_t(i));
  }
  d.Stop();
  ExpectError([&] { ParseTorchCheckpoint(MakeTorchFile(d.bytes(), {}), "x"); }, "too large");
  PickleWriter e;
  e.Proto().Op('0').Stop();
  ExpectError([&] { ParseTorchCheckpoint(MakeTorchFile(e.bytes(), {}), "x"); }, "stack underflow");
  PickleWriter g;
  g.Proto().Get(7).Stop();
  ExpectError([&] { ParseTorchCheckpoint(MakeTorchFile(g.bytes(), {}), "x"); }, "never stored");
  PickleWriter l;
  l.Proto().Op(0x8a).Op(9).Raw(std::string(9, '\xff')).Stop();
  ExpectError([&] { ParseTorchCheckpoint(MakeTorchFile(l.bytes(), {}), "x"); }, "64 bits");
  PickleWriter u;
  u.Proto().Op('X').Raw(std::string("\xff\xff\xff\x7f", 4)).Stop();
  ExpectError([&] { ParseTorchCheckpoint(MakeTorchFile(u.bytes(), {}), "x"); }, "truncated");
}

TEST(PytorchCheckpoint, RejectsArchivesThatAreNotCheckpoints) {
  ExpectError([] { ParseTorchCheckpoint("", "e.pth"); }, "too short");
  ExpectError([] { ParseTorchCheckpoint(std::string(100, 'x'), "e.pth"); }, "not a zip");
  ExpectError([] { ParseTorchCheckpoint(std::string("\x80\x02}q\x00.", 6), "old.pth"); }, "legacy");
  ExpectError(
      [] {
        ParseTorchCheckpoint(test::MakeZip({{"a/b.txt", "hi"}}), "z.zip");
      },
      "data.pkl");
  test::ZipOptions deflate;
  deflate.method = 8;
  ExpectError(
      [&] {
        ParseTorchCheckpoint(test::MakeZip({{"a/data.pkl", "x"}}, deflate), "z");
      },
      "compressed");
  PickleWriter p;
  p.Proto().EmptyDict().Stop();
  std::string big = test::MakeZip({{"a/data.pkl", p.bytes()}, {"a/byteorder", "big"}});
  ExpectError([&] { ParseTorchCheckpoint(big, "z"); }, "byte order");
}

// Every strict prefix of a small checkpoint, and every single-byte corruption of it, either
// loads or raises rim::Error: no crash, no other exception.
TEST(PytorchCheckpoint, TruncatedAndCorruptedFilesFailCleanly) {
  std::vector<float> s(12, 2.f);
  const std::string pkl = StateDictPickle({
      {"a", TensorOp("FloatStorage", "0", 12, 0, {3, 4}, {4, 1})},
      {"b", TensorOp("HalfStorage", "1", 2, 1, {1}, {1})},
  });
  const std::vector<uint16_t> h = {0x3c00, 0x4000};
  const std::string file = MakeTorchFile(pkl, {{"0", RawBytes(s)}, {"1", RawBytes(h)}});
  ASSERT_EQ(ParseTorchCheckpoint(file, "ok").size(), 2u);
  for (size_t n = 0; n < file.size(); ++n) {
    EXPECT_THROW(ParseTorchCheckpoint(file.substr(0, n), "cut"), Error) << "prefix " << n;
  }
  int loaded = 0;
  for (size_t i = 0; i < file.size(); ++i) {
    for (uint8_t flip : {0x01, 0x80, 0xff}) {
      std::string bad = file;
      bad[i] = char(uint8_t(bad[i]) ^ flip);
      try {
        ParseTorchCheckpoint(bad, "flip");
        ++loaded;
      } catch (const Error&) {
      }
    }
  }
  EXPECT_GT(loaded, 0);  // flips inside tensor data or padding still load
  // The pickle alone, cut at every byte inside an intact archive.
  for (size_t n = 0; n < pkl.size(); ++n) {
    EXPECT_THROW(ParseTorchCheckpoint(
                     MakeTorchFile(pkl.substr(0, n), {{"0", RawBytes(s)}, {"1", RawBytes(h)}}),
                     "cut pickle"),
                 Error)
        << "pickle prefix " << n;
  }
}

// The fuzzer's seeds and every input it ever crashed on (fuzz/corpus, fuzz/regressions) go
// through both readers in the normal (g++) build: loaded or rim::Error, nothing else.
TEST(PytorchCheckpoint, FuzzCorpusAndRegressionsReplay) {
  int files = 0;
  for (const char* sub : {"/fuzz/corpus", "/fuzz/regressions"}) {
    const std::string dir = test::SourceDir() + sub;
    if (!fs::is_directory(dir)) continue;
    for (const auto& f : fs::directory_iterator(dir)) {
      const std::string bytes = ReadFileToString(f.path().string());
      try {
        ParseTorchCheckpoint(bytes, f.path().string());
      } catch (const Error&) {
      }
      try {
        ParseSafetensors(bytes, f.path().string());
      } catch (const Error&) {
      }
      ++files;
    }
  }
  EXPECT_GE(files, 4);
}

// --- the fixtures written by torch.save ---

std::vector<fs::path> FixtureCheckpoints() {
  std::vector<fs::path> out;
  if (!fs::is_directory(CasesDir())) return out;
  for (const auto& dir : fs::directory_iterator(CasesDir())) {
    for (const auto& f : fs::directory_iterator(dir.path())) {
      if (f.path().extension() == ".pth") out.push_back(f.path());
    }
  }
  std::sort(out.begin(), out.end());
  return out;
}

TEST(PytorchCheckpointFixtures, DinoV2PthEqualsItsSafetensorsCopyBitwise) {
  const std::string dir = CasesDir() + "/dinov2_vit";
  if (!fs::exists(dir + "/weights.pth")) GTEST_SKIP() << "no fixtures at " << dir;
  TensorMap pth = ReadTorchCheckpoint(dir + "/weights.pth");
  SafetensorsFile st = ReadSafetensors(dir + "/weights.safetensors");
  ASSERT_EQ(pth.Names(), st.tensors.Names());  // same keys, same (state_dict) order
  EXPECT_EQ(pth.size(), 49u);
  EXPECT_EQ(pth.Names().front(), "cls_token");
  EXPECT_EQ(pth.Names()[1], "pos_embed");
  for (const auto& [name, t] : pth.items()) {
    const at::Tensor& r = st.tensors.At(name);
    ASSERT_EQ(t.scalar_type(), r.scalar_type()) << name;
    ASSERT_EQ(t.sizes(), r.sizes()) << name;
    at::Tensor a = t.contiguous(), b = r.contiguous();
    ASSERT_EQ(std::memcmp(a.data_ptr(), b.data_ptr(), size_t(a.nbytes())), 0) << name;
  }
  // The memory-mapped reader (which drops pages once copied) gives the same as the in-memory one.
  TensorMap again = ParseTorchCheckpoint(ReadFileToString(dir + "/weights.pth"), "copy");
  for (const auto& [name, t] : pth.items()) ASSERT_TRUE(torch::equal(t, again.At(name))) << name;
  // ReadTensorFile tells the two formats apart by content.
  EXPECT_EQ(ReadTensorFile(dir + "/weights.pth").format, "pytorch");
  EXPECT_EQ(ReadTensorFile(dir + "/weights.safetensors").format, "safetensors");
}

TEST(PytorchCheckpointFixtures, EveryCaseLoadsWithItsDeclaredCountsAndDtype) {
  auto files = FixtureCheckpoints();
  if (files.empty()) GTEST_SKIP() << "no fixtures under " << CasesDir();
  int checked = 0;
  for (const auto& f : files) {
    SCOPED_TRACE(f.string());
    TensorMap m = ReadTorchCheckpoint(f.string());
    const auto meta =
        nlohmann::json::parse(ReadFileToString((f.parent_path() / "case.json").string()));
    const std::string want_dtype = meta.value("weights_dtype", "float32");
    int64_t elements = 0;  // case.json counts exclude the num_batches_tracked counters
    for (const auto& [name, t] : m.items()) {
      if (name.size() >= 19 && name.compare(name.size() - 19, 19, "num_batches_tracked") == 0) {
        EXPECT_EQ(t.scalar_type(), at::kLong) << name;
        EXPECT_EQ(t.dim(), 0) << name;
      } else {
        elements += t.numel();
        EXPECT_EQ(std::string(c10::toString(t.scalar_type())),
                  want_dtype == "float16" ? "Half" : "Float")
            << name;
      }
    }
    if (f.filename() == "weights.pth") {
      EXPECT_EQ(int64_t(m.size()), meta.at("num_weight_tensors").get<int64_t>());
      EXPECT_EQ(elements, meta.at("num_weight_elements").get<int64_t>());
      ++checked;
    } else {
      EXPECT_GT(m.size(), 0u);
    }
  }
  EXPECT_GE(checked, 8);
}

TEST(PytorchCheckpointFixtures, DedodeGExtraWeightsAreADinoV2) {
  const std::string path = CasesDir() + "/dedode_descriptor_G/dinov2_weights.pth";
  if (!fs::exists(path)) GTEST_SKIP() << "no fixture " << path;
  TensorMap m = ReadTorchCheckpoint(path);
  ASSERT_TRUE(m.Contains("cls_token"));
  ASSERT_TRUE(m.Contains("patch_embed.proj.weight"));
  EXPECT_EQ(m.At("patch_embed.proj.weight").size(1), 3);
  EXPECT_EQ(m.At("patch_embed.proj.weight").size(2), 14);
  EXPECT_EQ(m.Names().front(), "cls_token");
  EXPECT_EQ(m.Names().back(), "norm.bias");
}

}  // namespace
}  // namespace rim::weights
