# One sub-folder per infer/ module (tests/infer/<module>/CMakeLists.txt when present).
foreach(sub core weights nets match retrieval verify localize export eval)
  if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/${sub}/CMakeLists.txt")
    add_subdirectory(${sub})
  endif()
endforeach()
