add_executable(trainmouse main.cpp)
target_link_libraries(trainmouse PRIVATE trainmouse_core trainmouse_sim CLI11::CLI11)
