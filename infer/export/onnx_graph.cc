#include "infer/export/onnx_graph.h"

#include <onnx/checker.h>
#include <onnx/defs/schema.h>
#include <onnx/onnx_pb.h>
#include <onnx/shape_inference/implementation.h>
#include <torch/torch.h>

#include <cstring>
#include <fstream>
#include <limits>
#include <sstream>

#include "data/core/check.h"
#include "data/core/fs.h"

namespace rim::deploy {
namespace {

int32_t ProtoType(OnnxType t) {
  switch (t) {
    case OnnxType::kFloat:
      return onnx::TensorProto::FLOAT;
    case OnnxType::kHalf:
      return onnx::TensorProto::FLOAT16;
    case OnnxType::kInt64:
      return onnx::TensorProto::INT64;
  }
  return onnx::TensorProto::UNDEFINED;
}

void SetShape(onnx::ValueInfoProto* vi, const std::string& name, const std::vector<int64_t>& shape,
              OnnxType type) {
  vi->set_name(name);
  auto* tt = vi->mutable_type()->mutable_tensor_type();
  tt->set_elem_type(ProtoType(type));
  auto* s = tt->mutable_shape();
  for (int64_t d : shape) s->add_dim()->set_dim_value(d);
}

void FillTensor(onnx::TensorProto* t, const std::string& name, const at::Tensor& value) {
  t->set_name(name);
  const at::Tensor c = value.contiguous().cpu();
  if (c.scalar_type() == at::kFloat) {
    t->set_data_type(onnx::TensorProto::FLOAT);
  } else if (c.scalar_type() == at::kHalf) {
    t->set_data_type(onnx::TensorProto::FLOAT16);
  } else if (c.scalar_type() == at::kLong) {
    t->set_data_type(onnx::TensorProto::INT64);
  } else {
    RIM_FAIL() << "ONNX export: no initializer type for " << c.scalar_type() << " (" << name << ")";
  }
  for (int64_t d : c.sizes()) t->add_dims(d);
  t->set_raw_data(c.data_ptr(), c.numel() * c.element_size());  // little-endian (x86/ARM)
}

std::string FirstLine(const std::string& s) {
  const size_t end = s.find('\n');
  return end == std::string::npos ? s : s.substr(0, end);
}

}  // namespace

std::string OnnxTypeName(OnnxType t) {
  switch (t) {
    case OnnxType::kFloat:
      return "float32";
    case OnnxType::kHalf:
      return "float16";
    case OnnxType::kInt64:
      return "int64";
  }
  return "?";
}

OnnxAttr OnnxAttr::Int(const std::string& name, int64_t v) {
  OnnxAttr a;
  a.name = name;
  a.kind = Kind::kInt;
  a.i = v;
  return a;
}
OnnxAttr OnnxAttr::Float(const std::string& name, float v) {
  OnnxAttr a;
  a.name = name;
  a.kind = Kind::kFloat;
  a.f = v;
  return a;
}
OnnxAttr OnnxAttr::Ints(const std::string& name, std::vector<int64_t> v) {
  OnnxAttr a;
  a.name = name;
  a.kind = Kind::kInts;
  a.ints = std::move(v);
  return a;
}
OnnxAttr OnnxAttr::Floats(const std::string& name, std::vector<float> v) {
  OnnxAttr a;
  a.name = name;
  a.kind = Kind::kFloats;
  a.floats = std::move(v);
  return a;
}
OnnxAttr OnnxAttr::String(const std::string& name, const std::string& v) {
  OnnxAttr a;
  a.name = name;
  a.kind = Kind::kString;
  a.s = v;
  return a;
}

struct OnnxGraph::Impl {
  onnx::ModelProto model;
  std::map<std::string, std::string> int_constants;     // key -> initializer name
  std::map<std::string, std::string> scalar_constants;  // "type:value" -> name
  std::map<std::string, int> op_counts;
};

OnnxGraph::OnnxGraph(const std::string& name) : impl_(std::make_unique<Impl>()) {
  impl_->model.mutable_graph()->set_name(name);
}

OnnxGraph::~OnnxGraph() = default;

void OnnxGraph::set_float_type(OnnxType t) {
  RIM_CHECK(t == OnnxType::kFloat || t == OnnxType::kHalf)
      << "ONNX export: the float type must be float32 or float16";
  float_type_ = t;
}

std::string OnnxGraph::Fresh(const std::string& hint) {
  return (hint.empty() ? std::string("v") : hint) + "_" + std::to_string(counter_++);
}

std::string OnnxGraph::Input(const std::string& name, const std::vector<int64_t>& shape,
                             OnnxType type) {
  SetShape(impl_->model.mutable_graph()->add_input(), name, shape, type);
  return name;
}

void OnnxGraph::Output(const std::string& value, const std::string& name,
                       const std::vector<int64_t>& shape, OnnxType type) {
  if (value != name) {
    auto* n = impl_->model.mutable_graph()->add_node();
    n->set_op_type("Identity");
    n->set_name("output_" + name);
    n->add_input(value);
    n->add_output(name);
    impl_->op_counts["Identity"]++;
  }
  SetShape(impl_->model.mutable_graph()->add_output(), name, shape, type);
}

std::string OnnxGraph::Weight(const at::Tensor& t, const std::string& hint) {
  RIM_CHECK(t.defined() && t.is_floating_point())
      << "ONNX export: weight '" << hint << "' must be a floating-point tensor";
  const std::string name = Fresh(hint);
  at::Tensor v = t.detach().to(at::kFloat);
  if (float_type_ == OnnxType::kHalf) v = v.to(at::kHalf);
  FillTensor(impl_->model.mutable_graph()->add_initializer(), name, v);
  weight_elements_ += t.numel();
  return name;
}

std::string OnnxGraph::Ints(const std::vector<int64_t>& v) {
  std::ostringstream key;
  key << "i1:";
  for (int64_t x : v) key << x << ",";
  auto it = impl_->int_constants.find(key.str());
  if (it != impl_->int_constants.end()) return it->second;
  const std::string name = Fresh("const_ints");
  FillTensor(impl_->model.mutable_graph()->add_initializer(), name,
             torch::tensor(v, torch::kLong).reshape({static_cast<int64_t>(v.size())}));
  impl_->int_constants[key.str()] = name;
  return name;
}

std::string OnnxGraph::IntScalar(int64_t v) {
  const std::string key = "i0:" + std::to_string(v);
  auto it = impl_->int_constants.find(key);
  if (it != impl_->int_constants.end()) return it->second;
  const std::string name = Fresh("const_int");
  FillTensor(impl_->model.mutable_graph()->add_initializer(), name,
             torch::tensor(v, torch::kLong).reshape({}));
  impl_->int_constants[key] = name;
  return name;
}

std::string OnnxGraph::Scalar(double v) {
  // The value as float32 (what a float tensor op with a double scalar computes with).
  const float f = static_cast<float>(v);
  std::ostringstream key;
  key.precision(std::numeric_limits<float>::max_digits10);
  key << OnnxTypeName(float_type_) << ":" << f;
  auto it = impl_->scalar_constants.find(key.str());
  if (it != impl_->scalar_constants.end()) return it->second;
  const std::string name = Fresh("const_scalar");
  at::Tensor t = torch::tensor(f, torch::kFloat).reshape({});
  if (float_type_ == OnnxType::kHalf) t = t.to(at::kHalf);
  FillTensor(impl_->model.mutable_graph()->add_initializer(), name, t);
  impl_->scalar_constants[key.str()] = name;
  return name;
}

std::vector<std::string> OnnxGraph::OpN(const std::string& op_type,
                                        const std::vector<std::string>& inputs, int num_outputs,
                                        const std::vector<OnnxAttr>& attrs,
                                        const std::string& hint) {
  auto* n = impl_->model.mutable_graph()->add_node();
  n->set_op_type(op_type);
  const std::string base = Fresh(hint.empty() ? op_type : hint);
  n->set_name(base);
  for (const auto& in : inputs) n->add_input(in);
  std::vector<std::string> outs;
  for (int i = 0; i < num_outputs; ++i) {
    outs.push_back(num_outputs == 1 ? base : base + "_" + std::to_string(i));
    n->add_output(outs.back());
  }
  for (const auto& a : attrs) {
    auto* p = n->add_attribute();
    p->set_name(a.name);
    switch (a.kind) {
      case OnnxAttr::Kind::kInt:
        p->set_type(onnx::AttributeProto::INT);
        p->set_i(a.i);
        break;
      case OnnxAttr::Kind::kFloat:
        p->set_type(onnx::AttributeProto::FLOAT);
        p->set_f(a.f);
        break;
      case OnnxAttr::Kind::kInts:
        p->set_type(onnx::AttributeProto::INTS);
        for (int64_t v : a.ints) p->add_ints(v);
        break;
      case OnnxAttr::Kind::kFloats:
        p->set_type(onnx::AttributeProto::FLOATS);
        for (float v : a.floats) p->add_floats(v);
        break;
      case OnnxAttr::Kind::kString:
        p->set_type(onnx::AttributeProto::STRING);
        p->set_s(a.s);
        break;
    }
  }
  impl_->op_counts[op_type]++;
  return outs;
}

std::string OnnxGraph::Op(const std::string& op_type, const std::vector<std::string>& inputs,
                          const std::vector<OnnxAttr>& attrs, const std::string& hint) {
  return OpN(op_type, inputs, 1, attrs, hint).front();
}

std::string OnnxGraph::Cast(const std::string& x, OnnxType from, OnnxType to) {
  if (from == to) return x;
  return Op("Cast", {x}, {OnnxAttr::Int("to", ProtoType(to))}, "cast");
}

std::map<std::string, int> OnnxGraph::OpCounts() const { return impl_->op_counts; }

std::string OnnxGraph::Serialize(const std::map<std::string, std::string>& metadata,
                                 const std::string& producer_version,
                                 const std::string& doc) const {
  onnx::ModelProto model = impl_->model;  // a copy: checks and inference annotate it
  model.set_ir_version(kIrVersion);
  model.set_producer_name("rim");
  model.set_producer_version(producer_version);
  model.set_doc_string(doc);
  auto* opset = model.add_opset_import();
  opset->set_domain("");
  opset->set_version(kOpset);
  for (const auto& [k, v] : metadata) {
    auto* p = model.add_metadata_props();
    p->set_key(k);
    p->set_value(v);
  }
  try {
    onnx::checker::check_model(model);
  } catch (const std::exception& e) {
    RIM_FAIL() << "ONNX export: onnx::checker rejected the graph: " << FirstLine(e.what());
  }
  try {
    onnx::ShapeInferenceOptions options(/*check_type=*/true, /*strict_mode=*/1,
                                        /*data_prop=*/false);
    onnx::shape_inference::InferShapes(model, onnx::OpSchemaRegistry::Instance(), options);
  } catch (const std::exception& e) {
    RIM_FAIL() << "ONNX export: shape inference failed: " << FirstLine(e.what());
  }
  const size_t bytes = model.ByteSizeLong();
  RIM_CHECK(bytes < (size_t{1} << 31))
      << "ONNX export: the model needs " << bytes / (1 << 20)
      << " MiB, above protobuf's 2 GiB limit (external data is not written); try --half";
  std::string out;
  RIM_CHECK(model.SerializeToString(&out)) << "ONNX export: protobuf serialisation failed";
  return out;
}

void OnnxGraph::Save(const std::string& path, const std::map<std::string, std::string>& metadata,
                     const std::string& producer_version, const std::string& doc) const {
  WriteFileAtomic(path, Serialize(metadata, producer_version, doc));
}

OnnxFileInfo ReadOnnxFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  RIM_CHECK(in.good()) << "cannot open ONNX file " << path;
  onnx::ModelProto model;
  RIM_CHECK(model.ParseFromIstream(&in)) << path << " is not an ONNX model (protobuf parse failed)";
  try {
    onnx::checker::check_model(model);
  } catch (const std::exception& e) {
    RIM_FAIL() << path << ": onnx::checker rejected the model: " << FirstLine(e.what());
  }
  OnnxFileInfo info;
  info.ir_version = model.ir_version();
  for (const auto& o : model.opset_import()) {
    if (o.domain().empty() || o.domain() == "ai.onnx") info.opset = o.version();
  }
  info.producer = model.producer_name();
  for (const auto& p : model.metadata_props()) info.metadata[p.key()] = p.value();
  for (const auto& v : model.graph().input()) info.inputs.push_back(v.name());
  for (const auto& v : model.graph().output()) info.outputs.push_back(v.name());
  for (const auto& n : model.graph().node()) info.op_counts[n.op_type()]++;
  for (const auto& t : model.graph().initializer()) {
    int64_t n = 1;
    for (int64_t d : t.dims()) n *= d;
    info.initializer_elements[onnx::TensorProto::DataType_Name(
        static_cast<onnx::TensorProto::DataType>(t.data_type()))] += n;
  }
  return info;
}

}  // namespace rim::deploy
