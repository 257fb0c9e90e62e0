add_library(trainmouse_sfm
  features.cpp
  motion_estimator.cpp
  sfm_tracker.cpp
)
target_include_directories(trainmouse_sfm PUBLIC ${PROJECT_SOURCE_DIR}/src)
target_link_libraries(trainmouse_sfm PUBLIC trainmouse_core)
