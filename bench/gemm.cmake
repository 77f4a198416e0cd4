# bench_gemm: make sure <cblas.h> is OpenBLAS's own (Debian also ships netlib's under the same name)
# and give oneDNN's OpenMP runtime and Eigen a thread-count knob (omp_set_num_threads).
if(TARGET bench_gemm)
  find_package(OpenBLAS CONFIG QUIET)
  if(BLAS_FOUND AND OpenBLAS_FOUND)
    target_include_directories(bench_gemm SYSTEM BEFORE PRIVATE ${OpenBLAS_INCLUDE_DIRS})  # C99 _Complex inside
  endif()
  find_package(OpenMP QUIET)
  if(OpenMP_CXX_FOUND)
    target_link_libraries(bench_gemm PRIVATE OpenMP::OpenMP_CXX)
  endif()
endif()
