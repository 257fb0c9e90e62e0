# The replay tool is a library of its own so that unit tests can use its summary.
add_library(trainmouse_replay replay.cpp)
target_link_libraries(trainmouse_replay
  PUBLIC trainmouse_core trainmouse_mouse trainmouse_fusion trainmouse_pipeline
  PRIVATE trainmouse_output Threads::Threads Boost::headers)

add_executable(trainmouse main.cpp)
target_link_libraries(trainmouse PRIVATE trainmouse_replay trainmouse_core trainmouse_mouse
                      trainmouse_sim CLI11::CLI11 Threads::Threads)
