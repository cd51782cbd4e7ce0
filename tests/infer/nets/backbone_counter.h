// Counts DINOv2 forwards as they run, independently of the code under test: every ViT forward
// does exactly one patch embedding, a top-level ATen convolution with a 14 x 14 kernel, and
// nothing else in the RIM models has such a kernel. Works for eager modules and TorchScript
// graphs alike (RecordFunction observes every dispatched ATen op; nested ops such as
// aten::_convolution inside aten::conv2d are not counted twice).
#pragma once

#include <ATen/record_function.h>

#include <atomic>
#include <memory>

namespace rim::test {

class BackboneCallCounter {
 public:
  BackboneCallCounter() {
    Count() = 0;
    handle_ = at::addThreadLocalCallback(at::RecordFunctionCallback(&Start, &End)
                                             .needsInputs(true)
                                             .scopes({at::RecordScope::FUNCTION}));
  }
  ~BackboneCallCounter() { at::removeCallback(handle_); }
  BackboneCallCounter(const BackboneCallCounter&) = delete;
  BackboneCallCounter& operator=(const BackboneCallCounter&) = delete;
  int count() const { return Count(); }

 private:
  static std::atomic<int>& Count() {
    static std::atomic<int> count{0};
    return count;
  }
  static int& Depth() {
    thread_local int depth = 0;
    return depth;
  }
  static std::unique_ptr<at::ObserverContext> Start(const at::RecordFunction& fn) {
    if (Depth()++ != 0) return nullptr;
    auto inputs = fn.inputs();
    if (inputs.size() >= 2 && inputs[1].isTensor()) {
      const at::Tensor& w = inputs[1].toTensor();
      if (w.defined() && w.dim() == 4 && w.size(2) == 14 && w.size(3) == 14) ++Count();
    }
    return nullptr;
  }
  static void End(const at::RecordFunction&, at::ObserverContext*) { --Depth(); }
  at::CallbackHandle handle_;
};

}  // namespace rim::test
