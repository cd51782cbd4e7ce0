rim_add_test(NAME export_test SRCS export_test.cc LINK rim_export)
rim_add_test(NAME export_commands_test SRCS commands_test.cc LINK rim_export_commands)
if(TARGET rim_onnx_export)  # optional: libonnx-dev (infer/export/CMakeLists.txt)
  # The ONNX graphs run in ONNX Runtime through node (scripts/onnx_run.js); skipped without it.
  rim_add_test(NAME export_onnx_test SRCS onnx_test.cc onnx_parity_test.cc LINK rim_onnx_export)
endif()
