# Runs one command and checks its exit code and output (ctest -P script):
#   cmake -DBIN=<program> -DARGS="a|b|c" -DCODE=<n> [-DOUT_RE=<regex>] [-DERR_RE=<regex>]
#         [-DERR_EMPTY=ON] -P expect.cmake
# ARGS separates arguments with '|' (a ';' would split the -D value); OUT_RE and ERR_RE must
# match stdout and stderr, ERR_EMPTY requires an empty stderr.
string(REPLACE "|" ";" _args "${ARGS}")
execute_process(COMMAND ${BIN} ${_args} RESULT_VARIABLE _rc OUTPUT_VARIABLE _out ERROR_VARIABLE _err)
set(_what "${BIN} ${ARGS}")
if(NOT "${_rc}" STREQUAL "${CODE}")
  message(FATAL_ERROR "${_what}: exit status ${_rc}, expected ${CODE}\nstdout:\n${_out}\nstderr:\n${_err}")
endif()
if(DEFINED OUT_RE AND NOT _out MATCHES "${OUT_RE}")
  message(FATAL_ERROR "${_what}: stdout does not match '${OUT_RE}':\n${_out}")
endif()
if(DEFINED ERR_RE AND NOT _err MATCHES "${ERR_RE}")
  message(FATAL_ERROR "${_what}: stderr does not match '${ERR_RE}':\n${_err}")
endif()
if(ERR_EMPTY AND NOT _err STREQUAL "")
  message(FATAL_ERROR "${_what}: expected nothing on stderr, got:\n${_err}")
endif()
