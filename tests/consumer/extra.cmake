# Consumer tests: tests/consumer/ is a downstream project built and run through
# `ctest --build-and-test` in every way a user can consume vlat. Each uses this build's compiler
# and build type but none of vlat's own flags (no -march=native, no warning flags from us).
set(_consumer_src ${CMAKE_CURRENT_LIST_DIR})
set(_consumer_bin ${CMAKE_CURRENT_BINARY_DIR}/consumer)

function(vlat_add_consumer_test name)
  add_test(NAME consumer_${name}
    COMMAND ${CMAKE_CTEST_COMMAND} --build-and-test ${_consumer_src} ${_consumer_bin}/${name}
            --build-generator ${CMAKE_GENERATOR}
            --build-makeprogram ${CMAKE_MAKE_PROGRAM}
            --build-noclean
            --build-options -DCMAKE_CXX_COMPILER=${CMAKE_CXX_COMPILER}
                            -DCMAKE_BUILD_TYPE=${CMAKE_BUILD_TYPE}
                            -DCMAKE_FIND_PACKAGE_NO_PACKAGE_REGISTRY=ON
                            -DVLAT_EXPECTED_VERSION=${PROJECT_VERSION}
                            ${ARGN}
            --test-command consumer_app)
  set_tests_properties(consumer_${name} PROPERTIES LABELS consumer TIMEOUT 600)
endfunction()

vlat_add_consumer_test(add_subdirectory -DCONSUMER_MODE=add_subdirectory -DVLAT_SOURCE_DIR=${PROJECT_SOURCE_DIR})
vlat_add_consumer_test(fetchcontent -DCONSUMER_MODE=fetchcontent -DVLAT_SOURCE_DIR=${PROJECT_SOURCE_DIR})

# FetchContent from a URL: a source tarball holding only what a release needs to be consumed
# (the top-level CMakeLists.txt, cmake/, include/, LICENSE, README.md), so the test also proves
# that consuming vlat needs nothing from tests/, bench/, examples/ or docs/.
set(_tarball ${_consumer_bin}/vlat-src.tar.gz)
add_test(NAME consumer_source_tarball
  COMMAND ${CMAKE_COMMAND} -DVLAT_SOURCE_DIR=${PROJECT_SOURCE_DIR} -DTARBALL=${_tarball}
          -DCONSUMER_BUILD_DIR=${_consumer_bin}/fetchcontent_url -P ${_consumer_src}/tarball.cmake)
set_tests_properties(consumer_source_tarball PROPERTIES FIXTURES_SETUP vlat_tarball LABELS consumer)
vlat_add_consumer_test(fetchcontent_url -DCONSUMER_MODE=fetchcontent_url -DVLAT_URL=file://${_tarball})
set_tests_properties(consumer_fetchcontent_url PROPERTIES FIXTURES_REQUIRED vlat_tarball)

if(VLAT_INSTALL)
  # (a) the build-tree export written by export(EXPORT ...) in the top-level CMakeLists.txt.
  vlat_add_consumer_test(find_package_build_tree -DCONSUMER_MODE=find_package
    -Dvlat_DIR=${PROJECT_BINARY_DIR} -DVLAT_EXPECTED_DIR_PREFIX=${PROJECT_BINARY_DIR})
  # (b) a real install into a fresh prefix inside the build tree, found through CMAKE_PREFIX_PATH.
  set(_prefix ${_consumer_bin}/prefix)
  add_test(NAME consumer_install
    COMMAND ${CMAKE_COMMAND} -DVLAT_BUILD_DIR=${PROJECT_BINARY_DIR} -DPREFIX=${_prefix} -P ${_consumer_src}/install.cmake)
  set_tests_properties(consumer_install PROPERTIES FIXTURES_SETUP vlat_installed LABELS consumer)
  vlat_add_consumer_test(find_package_installed -DCONSUMER_MODE=find_package
    -DCMAKE_PREFIX_PATH=${_prefix} -DVLAT_EXPECTED_DIR_PREFIX=${_prefix} -DCONSUMER_EXTERN_KERNELS=ON)
  set_tests_properties(consumer_find_package_installed PROPERTIES FIXTURES_REQUIRED vlat_installed)
endif()
