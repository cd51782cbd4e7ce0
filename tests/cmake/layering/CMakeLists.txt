# A project that breaks a "must not reach" rule through a private link two steps away: configuring
# it must fail and name the chain (ctest layering_rule_fails, tests/CMakeLists.txt).
cmake_minimum_required(VERSION 3.18)
project(rim_layering_check LANGUAGES NONE)
include("${RIM_HELPERS}")
add_library(forbidden_lib INTERFACE)
add_library(mid_lib INTERFACE)
target_link_libraries(mid_lib INTERFACE $<LINK_ONLY:forbidden_lib>)
add_library(onboard_lib INTERFACE)
target_link_libraries(onboard_lib INTERFACE mid_lib)
rim_must_not_reach(TARGETS onboard_lib NOT_REACH forbidden_lib)
rim_check_layering()
