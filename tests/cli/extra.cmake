# The command-line rules of every example binary (examples/common/cli.hpp): --help prints the
# usage on stdout and exits 0 with nothing on stderr; a malformed count is a usage error (exit 2)
# naming the flag, in the `--flag value` and the `--flag=value` spelling; an unknown option and
# a value given to a toggle are usage errors. Nothing here trains: every case stops in parsing.
if(VLAT_BUILD_EXAMPLES)
  set(_expect ${CMAKE_CURRENT_LIST_DIR}/expect.cmake)
  function(vlat_cli_test name bin args code)
    add_test(NAME cli_${name} COMMAND ${CMAKE_COMMAND} -DBIN=$<TARGET_FILE:${bin}> "-DARGS=${args}" -DCODE=${code} ${ARGN}
                                      -P ${_expect})
    set_tests_properties(cli_${name} PROPERTIES LABELS cli TIMEOUT 60)
  endfunction()
  foreach(bin actalign action_heads anchor_align diva univla train_flow_policy pretrain_vqa sim_tour render_demo
              train_mlp_regression hello_vlat)
    vlat_cli_test(${bin}_help ${bin} "--help" 0 "-DOUT_RE=usage: ${bin}" -DERR_EMPTY=ON)
    vlat_cli_test(${bin}_unknown_option ${bin} "--no-such-flag" 2 "-DERR_RE=--no-such-flag")
  endforeach()
  # Counts: not integers, negative, out of range; the flag is named.
  foreach(bin actalign action_heads anchor_align diva univla train_flow_policy)
    vlat_cli_test(${bin}_batch_fraction ${bin} "--batch|2.9" 2 "-DERR_RE=--batch: '2.9' is not an integer")
    vlat_cli_test(${bin}_batch_equals ${bin} "--batch=1e30" 2 "-DERR_RE=--batch: '1e30' is not an integer")
    vlat_cli_test(${bin}_quick_value ${bin} "--quick=1" 2 "-DERR_RE=--quick takes no value")
  endforeach()
  vlat_cli_test(train_flow_policy_steps_negative train_flow_policy "--steps|-1" 2 "-DERR_RE=--steps: '-1' is negative")
  vlat_cli_test(train_flow_policy_steps_huge train_flow_policy "--steps=99999999999999999999" 2 "-DERR_RE=out of range")
  vlat_cli_test(train_flow_policy_lr_nan train_flow_policy "--lr|nan" 2 "-DERR_RE=--lr: 'nan' is not a finite number")
  vlat_cli_test(pretrain_vqa_steps_word pretrain_vqa "--steps|x" 2 "-DERR_RE=--steps: 'x' is not an integer")
  vlat_cli_test(sim_tour_fraction sim_tour "2.9" 2 "-DERR_RE=init_states_per_task: '2.9' is not an integer")
  vlat_cli_test(render_demo_huge render_demo ".|1e30" 2 "-DERR_RE=size: '1e30' is not an integer")
  vlat_cli_test(train_mlp_regression_nan train_mlp_regression "nan" 2 "-DERR_RE=steps: 'nan' is not an integer")
  vlat_cli_test(hello_vlat_argument hello_vlat "x" 2 "-DERR_RE=too many arguments")
endif()
