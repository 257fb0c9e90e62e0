# One library per folder: the CMake dependency graph is the architecture (DESIGN.md).
add_subdirectory(core)
add_subdirectory(mouse)
add_subdirectory(sfm)
add_subdirectory(tags)
add_subdirectory(fusion)
add_subdirectory(output)
add_subdirectory(pipeline)
add_subdirectory(app)
