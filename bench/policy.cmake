# bench_policy: RefPolicy-S beside LibTorch (Debian libtorch-dev) when CMake finds it. LibTorch is
# linked into this binary only; its headers are SYSTEM so vlat's -Wpedantic applies to our code.
# LibTorch 1.13's headers do not compile as C++20 under clang with libstdc++ 12 (c10::IValue is
# used while incomplete in ATen/core/List.h), so clang builds measure the vlat side only.
if(TARGET bench_policy AND CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(STATUS "bench_policy: LibTorch skipped under ${CMAKE_CXX_COMPILER_ID} (its headers need GCC in C++20)")
elseif(TARGET bench_policy)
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
