# One library per folder: the CMake dependency graph is the architecture (DESIGN.md).
add_subdirectory(core)
add_subdirectory(mouse)
add_subdirectory(app)
