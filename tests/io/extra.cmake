# Fuzz target for the safetensors reader (fuzz/fuzz_safetensors.cpp).
#  * fuzz_safetensors_replay: the target + fuzz/replay_main.cpp, with ASan/UBSan, replays the
#    committed seed corpus on every build (any compiler).
#  * fuzz_safetensors (clang only): the libFuzzer binary; ctest runs it for 10 s from the corpus,
#    writing new inputs to the build tree, never to the source tree.
set(_fuzz_dir ${PROJECT_SOURCE_DIR}/fuzz)
set(_fuzz_corpus ${_fuzz_dir}/corpus/safetensors)
option(VLAT_FUZZ_SANITIZE "Build the fuzz corpus replay with ASan and UBSan" ON)
set(_fuzz_san -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)

add_executable(fuzz_safetensors_replay ${_fuzz_dir}/fuzz_safetensors.cpp ${_fuzz_dir}/replay_main.cpp)
vlat_target_defaults(fuzz_safetensors_replay)
if(VLAT_FUZZ_SANITIZE)
  target_compile_options(fuzz_safetensors_replay PRIVATE ${_fuzz_san})
  target_link_options(fuzz_safetensors_replay PRIVATE ${_fuzz_san})
endif()
add_test(NAME fuzz_safetensors_replay COMMAND fuzz_safetensors_replay ${_fuzz_corpus})

if(CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  add_executable(fuzz_safetensors ${_fuzz_dir}/fuzz_safetensors.cpp)
  vlat_target_defaults(fuzz_safetensors)
  target_compile_options(fuzz_safetensors PRIVATE -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined)
  target_link_options(fuzz_safetensors PRIVATE -fsanitize=fuzzer,address,undefined)
  set(_fuzz_work ${CMAKE_CURRENT_BINARY_DIR}/fuzz_safetensors_corpus)
  add_test(NAME fuzz_safetensors_corpus_dir COMMAND ${CMAKE_COMMAND} -E make_directory ${_fuzz_work})
  set_tests_properties(fuzz_safetensors_corpus_dir PROPERTIES FIXTURES_SETUP fuzz_safetensors_work)
  add_test(NAME fuzz_safetensors_10s COMMAND fuzz_safetensors -max_total_time=10 -max_len=4096 -print_final_stats=1
           ${_fuzz_work} ${_fuzz_corpus})
  set_tests_properties(fuzz_safetensors_10s PROPERTIES FIXTURES_REQUIRED fuzz_safetensors_work TIMEOUT 120)
endif()
