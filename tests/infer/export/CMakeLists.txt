rim_add_test(NAME export_test SRCS export_test.cc LINK rim_export)
rim_add_test(NAME export_commands_test SRCS commands_test.cc LINK rim_export_commands)
