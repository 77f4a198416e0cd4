# bench_policy: RefPolicy-S beside LibTorch (Debian libtorch-dev) when CMake finds it. LibTorch is
# linked into this binary only; its headers are SYSTEM so vlat's -Wpedantic applies to our code.
if(TARGET bench_policy)
  find_package(Torch CONFIG QUIET PATHS /usr/lib/x86_64-linux-gnu/cmake/Torch /usr/lib/aarch64-linux-gnu/cmake/Torch)
  if(Torch_FOUND)
    target_include_directories(bench_policy SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
    target_link_libraries(bench_policy PRIVATE ${TORCH_LIBRARIES})
    target_compile_definitions(bench_policy PRIVATE VLAT_HAVE_LIBTORCH=1)
    message(STATUS "bench_policy: LibTorch ${Torch_VERSION} found")
  else()
    message(STATUS "bench_policy: LibTorch not found (vlat side only)")
  endif()
endif()
