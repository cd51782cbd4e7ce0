# One sub-folder per infer/ module.
foreach(sub weights nets match retrieval verify localize export eval)
  add_subdirectory(${sub})
endforeach()
