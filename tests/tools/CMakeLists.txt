# Test-only tools (not installed).
if(TARGET trainmouse_output)
  # Prints the C++ CAN signal table and writes sample frames for the DBC check (can_codec_dbc).
  add_executable(can_codec_tool can_codec_tool.cpp)
  target_link_libraries(can_codec_tool PRIVATE trainmouse_output)
endif()
