# One sub-folder per data/ module; the data commands (data/commands.cc) here.
add_subdirectory(geo)
add_subdirectory(mesh)
add_subdirectory(tiles)
add_subdirectory(render)
add_subdirectory(db)
add_subdirectory(photos)
rim_add_test(NAME data_commands_test NO_TORCH SRCS commands_test.cc LINK rim_data_commands)
