# Parity against the official implementations: one test per fixture case (ctest -R parity).
# Each component adds its <component>_parity.cc here; libraries that exist are linked.
file(GLOB parity_components CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*_parity.cc")
set(parity_links rim_weights)
foreach(lib rim_nets rim_match rim_losses)
  if(TARGET ${lib})
    list(APPEND parity_links ${lib})
  endif()
endforeach()
rim_add_test(NAME parity_test PREFIX ""
  SRCS parity_test.cc ${parity_components}
  LINK ${parity_links} LABELS parity)
