# Packs the files a consumer of vlat needs into a source tarball and clears the consumer build
# that fetches it (FetchContent would otherwise keep an old extraction):
#   cmake -DVLAT_SOURCE_DIR=... -DTARBALL=... -DCONSUMER_BUILD_DIR=... -P tarball.cmake
file(REMOVE_RECURSE "${CONSUMER_BUILD_DIR}")
get_filename_component(_dir "${TARBALL}" DIRECTORY)
file(MAKE_DIRECTORY "${_dir}")
execute_process(COMMAND "${CMAKE_COMMAND}" -E tar czf "${TARBALL}" CMakeLists.txt cmake include LICENSE README.md
                WORKING_DIRECTORY "${VLAT_SOURCE_DIR}" RESULT_VARIABLE rc)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "packing ${TARBALL} from ${VLAT_SOURCE_DIR} failed (${rc})")
endif()
