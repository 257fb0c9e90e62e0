# SocketCAN transmitter (Linux raw CAN sockets); depends on src/core only.
add_library(trainmouse_socketcan
  socketcan_transmitter.cpp
)
target_include_directories(trainmouse_socketcan PUBLIC ${PROJECT_SOURCE_DIR}/drivers)
target_link_libraries(trainmouse_socketcan PUBLIC trainmouse_core)
