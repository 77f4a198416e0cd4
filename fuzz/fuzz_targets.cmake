# vlat_add_fuzz_target(<name>): fuzz/fuzz_<name>.cpp with its seed corpus fuzz/corpus/<name>/.
#  * fuzz_<name>_replay: the target + fuzz/replay_main.cpp, with ASan/UBSan
#    (VLAT_FUZZ_SANITIZE), replays the committed corpus on every build (any compiler);
#    ctest entry fuzz_<name>_replay, label fuzz_replay.
#  * fuzz_<name> (clang only): the libFuzzer binary; ctest entry fuzz_<name>_<N>s (label fuzz)
#    runs it for VLAT_FUZZ_SECONDS from the corpus, writing new inputs to the build tree, never
#    to the source tree.
include_guard(GLOBAL)
set(VLAT_FUZZ_DIR ${PROJECT_SOURCE_DIR}/fuzz)
option(VLAT_FUZZ_SANITIZE "Build the fuzz corpus replays with ASan and UBSan" ON)
set(VLAT_FUZZ_SECONDS 10 CACHE STRING "Seconds of each libFuzzer ctest run (clang builds)")
set(_vlat_fuzz_san -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)

function(vlat_add_fuzz_target name)
  set(_src ${VLAT_FUZZ_DIR}/fuzz_${name}.cpp)
  set(_corpus ${VLAT_FUZZ_DIR}/corpus/${name})
  add_executable(fuzz_${name}_replay ${_src} ${VLAT_FUZZ_DIR}/replay_main.cpp)
  vlat_target_defaults(fuzz_${name}_replay HEADER_ONLY)
  # -O1 -g (the last -O wins): enough for a corpus replay, and it keeps this build step short.
  target_compile_options(fuzz_${name}_replay PRIVATE -O1 -g)
  if(VLAT_FUZZ_SANITIZE)
    target_compile_options(fuzz_${name}_replay PRIVATE ${_vlat_fuzz_san})
    target_link_options(fuzz_${name}_replay PRIVATE ${_vlat_fuzz_san})
  endif()
  add_test(NAME fuzz_${name}_replay COMMAND fuzz_${name}_replay ${_corpus})
  set_tests_properties(fuzz_${name}_replay PROPERTIES LABELS fuzz_replay TIMEOUT 300)

  if(CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    add_executable(fuzz_${name} ${_src})
    vlat_target_defaults(fuzz_${name} HEADER_ONLY)
    target_compile_options(fuzz_${name} PRIVATE -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined)
    target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer,address,undefined)
    set(_work ${CMAKE_CURRENT_BINARY_DIR}/fuzz_${name}_corpus)
    add_test(NAME fuzz_${name}_corpus_dir COMMAND ${CMAKE_COMMAND} -E make_directory ${_work})
    set_tests_properties(fuzz_${name}_corpus_dir PROPERTIES FIXTURES_SETUP fuzz_${name}_work LABELS fuzz)
    set(_run fuzz_${name}_${VLAT_FUZZ_SECONDS}s)
    add_test(NAME ${_run} COMMAND fuzz_${name} -max_total_time=${VLAT_FUZZ_SECONDS} -max_len=4096 -print_final_stats=1
             ${_work} ${_corpus})
    set_tests_properties(${_run} PROPERTIES FIXTURES_REQUIRED fuzz_${name}_work LABELS fuzz TIMEOUT 300)
  endif()
endfunction()
