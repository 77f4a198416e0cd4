# Each recipe adds its example run in tests/recipes/<recipe>.cmake.
file(GLOB _recipe_rules CONFIGURE_DEPENDS ${CMAKE_CURRENT_LIST_DIR}/*.cmake)
list(REMOVE_ITEM _recipe_rules ${CMAKE_CURRENT_LIST_DIR}/extra.cmake)
list(SORT _recipe_rules)
foreach(f IN LISTS _recipe_rules)
  include(${f})
endforeach()
