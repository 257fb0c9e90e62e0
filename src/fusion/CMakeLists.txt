add_library(trainmouse_fusion navigation_fusion.cpp scale_calibration.cpp train_motion_filter.cpp)
target_include_directories(trainmouse_fusion PUBLIC ${PROJECT_SOURCE_DIR}/src)
target_link_libraries(trainmouse_fusion PUBLIC trainmouse_core PRIVATE Boost::headers)
