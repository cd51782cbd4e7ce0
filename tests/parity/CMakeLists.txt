# Parity against the official implementations (ctest -R parity). The ctest entries are made when
# ctest runs, from the fixture root that run is given ($RIM_REFERENCE_DIR, default
# ../shared/reference): parity_cases.cmake lists its cases every time (no cached list), one entry
# parity.<case> each, and one failing entry parity.no_cases when it has none. A component adds its
# <component>_parity.cc here; a case whose component is not registered fails.
rim_add_test(NAME parity_test NO_DISCOVERY
  SRCS parity_test.cc
       dinov2_vit_parity.cc salad_aggregator_parity.cc dino_salad_parity.cc
       dedode_vgg_encoder_parity.cc dedode_detector_parity.cc dedode_descriptor_parity.cc
       dual_softmax_matcher_parity.cc losses_parity.cc
  LINK rim_weights rim_nets rim_match rim_losses)
set(RIM_PARITY_DEFAULT_ROOT "${PROJECT_SOURCE_DIR}/../shared/reference")
set(RIM_PARITY_SOURCE_DIR "${PROJECT_SOURCE_DIR}")
configure_file(parity_cases.cmake.in "${CMAKE_CURRENT_BINARY_DIR}/parity_cases.cmake.gen" @ONLY)
file(GENERATE OUTPUT "${CMAKE_CURRENT_BINARY_DIR}/parity_cases.cmake"
     INPUT "${CMAKE_CURRENT_BINARY_DIR}/parity_cases.cmake.gen")
set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES "${CMAKE_CURRENT_BINARY_DIR}/parity_cases.cmake")

# The listing itself: other roots give their cases (or a failing parity.no_cases), and the default
# root's cases come back on the next run.
add_test(NAME parity_listing
  COMMAND bash "${CMAKE_CURRENT_SOURCE_DIR}/listing_test.sh" "${CMAKE_CURRENT_BINARY_DIR}"
          "${RIM_PARITY_DEFAULT_ROOT}")
set_tests_properties(parity_listing PROPERTIES LABELS parity)
