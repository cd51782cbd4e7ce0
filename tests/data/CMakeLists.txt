# One sub-folder per data/ module (tests/data/<module>/CMakeLists.txt when present).
foreach(sub core geo mesh render db datasets)
  if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/${sub}/CMakeLists.txt")
    add_subdirectory(${sub})
  endif()
endforeach()
