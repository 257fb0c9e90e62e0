# Command-line tests of the trainmouse executable, with the independent sequence checker.
add_test(NAME cli_simulate_validate
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/cli_simulate_validate.sh $<TARGET_FILE:trainmouse>
          ${PROJECT_SOURCE_DIR})
set_tests_properties(cli_simulate_validate PROPERTIES LABELS integration TIMEOUT 300)

add_test(NAME cli_bad_input
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/cli_bad_input.sh $<TARGET_FILE:trainmouse>
          ${PROJECT_SOURCE_DIR})
set_tests_properties(cli_bad_input PROPERTIES LABELS integration TIMEOUT 120)

add_test(NAME sequence_geometry_check
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/sequence_geometry_check.sh $<TARGET_FILE:trainmouse>
          ${PROJECT_SOURCE_DIR})
set_tests_properties(sequence_geometry_check PROPERTIES LABELS integration TIMEOUT 600
  SKIP_RETURN_CODE 77)

add_test(NAME cli_replay
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/cli_replay.sh $<TARGET_FILE:trainmouse>
          ${PROJECT_SOURCE_DIR})
set_tests_properties(cli_replay PROPERTIES LABELS integration TIMEOUT 900)
