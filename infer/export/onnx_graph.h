// A small writer of ONNX graphs (opset 17) for `rim export --format onnx`.
//
// LibTorch's ONNX exporter lives in Python, so the RIM exporter builds the graph itself: each
// module's emitter (onnx_rim.h) appends ONNX nodes to an OnnxGraph, the weights become
// initializers, and Save() writes a ModelProto (Debian's libonnx: the protobuf schema) after
// onnx::checker::check_model and strict shape inference have accepted it.
//
// Values are named by strings (ONNX's own scheme); every helper returns the name of its output.
// The floating type of what is emitted (kFloat or kHalf, `--half`) is a graph-wide state that an
// emitter can switch for a region with FloatTypeScope (e.g. Sinkhorn and the keypoint softmax run
// in float32 inside a float16 graph). This header does not include the ONNX headers.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

namespace rim::deploy {

enum class OnnxType { kFloat, kHalf, kInt64 };
std::string OnnxTypeName(OnnxType t);

// One node attribute.
struct OnnxAttr {
  enum class Kind { kInt, kFloat, kInts, kFloats, kString };
  std::string name;
  Kind kind = Kind::kInt;
  int64_t i = 0;
  float f = 0;
  std::vector<int64_t> ints;
  std::vector<float> floats;
  std::string s;

  static OnnxAttr Int(const std::string& name, int64_t v);
  static OnnxAttr Float(const std::string& name, float v);
  static OnnxAttr Ints(const std::string& name, std::vector<int64_t> v);
  static OnnxAttr Floats(const std::string& name, std::vector<float> v);
  static OnnxAttr String(const std::string& name, const std::string& v);
};

class OnnxGraph {
 public:
  static constexpr int kOpset = 17;
  static constexpr int kIrVersion = 8;  // ONNX 1.12's IR (opset 17)

  explicit OnnxGraph(const std::string& name);
  ~OnnxGraph();
  OnnxGraph(const OnnxGraph&) = delete;
  OnnxGraph& operator=(const OnnxGraph&) = delete;

  // The floating type of weights, scalar constants and Cast targets emitted from now on.
  void set_float_type(OnnxType t);
  OnnxType float_type() const { return float_type_; }

  // A graph input of a fixed shape.
  std::string Input(const std::string& name, const std::vector<int64_t>& shape, OnnxType type);
  // Declares `value` as the graph output `name` (an Identity renames it when needed) of this
  // fixed shape and type; shape inference must agree.
  void Output(const std::string& value, const std::string& name, const std::vector<int64_t>& shape,
              OnnxType type);

  // A floating-point tensor as an initializer of the current float type (cast from float32).
  std::string Weight(const at::Tensor& t, const std::string& hint);
  // An int64 1-D constant (shapes, axes, sizes), deduplicated.
  std::string Ints(const std::vector<int64_t>& v);
  // An int64 scalar (0-d) constant, e.g. a Gather index.
  std::string IntScalar(int64_t v);
  // A 0-d floating constant of the current float type, deduplicated.
  std::string Scalar(double v);

  // One node with one output; returns the output's name.
  std::string Op(const std::string& op_type, const std::vector<std::string>& inputs,
                 const std::vector<OnnxAttr>& attrs = {}, const std::string& hint = "");
  // One node with `num_outputs` outputs.
  std::vector<std::string> OpN(const std::string& op_type, const std::vector<std::string>& inputs,
                               int num_outputs, const std::vector<OnnxAttr>& attrs = {},
                               const std::string& hint = "");
  // Cast unless `from` already is `to`.
  std::string Cast(const std::string& x, OnnxType from, OnnxType to);

  // Writes the model file atomically: opset 17, the metadata as metadata_props, producer "rim".
  // Before writing, onnx::checker::check_model and strict shape inference (which must agree with
  // the declared output shapes) run; a failure throws rim::Error with their message. The model
  // must serialise below protobuf's 2 GiB limit.
  void Save(const std::string& path, const std::map<std::string, std::string>& metadata,
            const std::string& producer_version, const std::string& doc) const;
  // The serialised model (same checks), for tests.
  std::string Serialize(const std::map<std::string, std::string>& metadata,
                        const std::string& producer_version, const std::string& doc) const;

  // Nodes per op type (tests: no GELU / no BatchNormalization in the graph).
  std::map<std::string, int> OpCounts() const;
  int64_t num_weight_elements() const { return weight_elements_; }

 private:
  std::string Fresh(const std::string& hint);

  struct Impl;
  std::unique_ptr<Impl> impl_;
  OnnxType float_type_ = OnnxType::kFloat;
  int64_t counter_ = 0;
  int64_t weight_elements_ = 0;
};

// What an ONNX file holds, read back (tests, `rim export` messages): it must pass the checker.
struct OnnxFileInfo {
  int64_t ir_version = 0;
  int64_t opset = 0;
  std::string producer;
  std::map<std::string, std::string> metadata;          // metadata_props
  std::vector<std::string> inputs, outputs;             // graph input / output names, in order
  std::map<std::string, int> op_counts;                 // nodes per op type
  std::map<std::string, int64_t> initializer_elements;  // per element type name
};
OnnxFileInfo ReadOnnxFile(const std::string& path);

// Switches the graph's float type for a scope.
class FloatTypeScope {
 public:
  FloatTypeScope(OnnxGraph& g, OnnxType t) : g_(g), saved_(g.float_type()) { g_.set_float_type(t); }
  ~FloatTypeScope() { g_.set_float_type(saved_); }
  FloatTypeScope(const FloatTypeScope&) = delete;
  FloatTypeScope& operator=(const FloatTypeScope&) = delete;

 private:
  OnnxGraph& g_;
  OnnxType saved_;
};

}  // namespace rim::deploy
