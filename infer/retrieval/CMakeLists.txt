# Retrieval: exact chunked Top-K by inner product and the memory-mapped database index (the cached
# database tuples of Section 3.5: global descriptor, keypoints, local descriptors per view).
rim_add_library(NAME rim_retrieval
  SRCS topk.cc index.cc
  PUBLIC_LINK rim_weights rim_infer_core
  PRIVATE_LINK nlohmann_json::nlohmann_json)
