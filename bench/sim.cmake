# bench_sim's Eigen baseline (JacobiSVD) makes g++ 12 report -Wmaybe-uninitialized inside Eigen's
# AVX-512 reductions (avx512fintrin.h, a false positive of the compiler on Eigen 3.4 code); vlat's own
# code in this binary builds without it.
if(TARGET bench_sim AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(bench_sim PRIVATE -Wno-maybe-uninitialized)
endif()
