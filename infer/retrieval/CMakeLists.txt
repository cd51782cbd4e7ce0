# Retrieval: exact chunked Top-K by inner product and the memory-mapped database index (the cached
# database tuples of Section 3.5: global descriptor, keypoints, local descriptors per view).
rim_add_library(NAME rim_retrieval
  SRCS topk.cc index.cc ann.cc
  PUBLIC_LINK rim_weights rim_infer_core
  PRIVATE_LINK nlohmann_json::nlohmann_json)
if(RIM_HAVE_FAISS)
  target_link_libraries(rim_retrieval PRIVATE faiss)
  target_compile_definitions(rim_retrieval PRIVATE RIM_HAVE_FAISS=1)
endif()
