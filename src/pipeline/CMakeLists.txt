add_library(trainmouse_pipeline
  camera_acquisition.cpp
  navigation_loop.cpp
  navigation_step.cpp
  realtime.cpp
  tag_worker.cpp
  trigger_generator.cpp
)
target_include_directories(trainmouse_pipeline PUBLIC ${PROJECT_SOURCE_DIR}/src)
target_link_libraries(trainmouse_pipeline
  PUBLIC trainmouse_core trainmouse_mouse trainmouse_sfm trainmouse_fusion trainmouse_output Threads::Threads)
