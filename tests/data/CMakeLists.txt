# One sub-folder per data/ module.
add_subdirectory(geo)
add_subdirectory(mesh)
add_subdirectory(tiles)
add_subdirectory(render)
add_subdirectory(db)
