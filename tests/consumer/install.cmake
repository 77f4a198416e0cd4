# Installs the configured vlat build tree into a fresh prefix (ctest fixture for the
# installed-package consumer test):  cmake -DVLAT_BUILD_DIR=... -DPREFIX=... -P install.cmake
file(REMOVE_RECURSE "${PREFIX}")
execute_process(COMMAND "${CMAKE_COMMAND}" --install "${VLAT_BUILD_DIR}" --prefix "${PREFIX}" RESULT_VARIABLE rc)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "cmake --install into ${PREFIX} failed (${rc})")
endif()
if(NOT EXISTS "${PREFIX}/share/cmake/vlat/vlatConfig.cmake" OR NOT EXISTS "${PREFIX}/include/vlat/vlat.hpp")
  message(FATAL_ERROR "install into ${PREFIX} lacks share/cmake/vlat/vlatConfig.cmake or include/vlat/vlat.hpp")
endif()
