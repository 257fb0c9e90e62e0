add_library(trainmouse_mouse
  keyframe_correlator.cpp
  rectifier.cpp
  track_odometer.cpp
  track_pose.cpp
)
target_include_directories(trainmouse_mouse PUBLIC ${PROJECT_SOURCE_DIR}/src)
target_link_libraries(trainmouse_mouse PUBLIC trainmouse_core)
