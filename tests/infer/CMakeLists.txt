# One sub-folder per infer/ module.
foreach(sub core weights nets match retrieval verify localize export eval bench)
  add_subdirectory(${sub})
endforeach()
