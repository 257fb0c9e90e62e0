# Benchmarks (Google Benchmark): speed and accuracy targets live here, not in timed unit tests.
find_package(benchmark REQUIRED)
add_executable(bench_simulator bench_simulator.cpp)
target_link_libraries(bench_simulator PRIVATE trainmouse_core trainmouse_sim benchmark::benchmark)
target_compile_definitions(bench_simulator PRIVATE TRAINMOUSE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# Accuracy tables (sub-pixel sweep, scenarios) and time/allocations per frame of src/mouse.
add_executable(bench_mouse bench_mouse.cpp)
target_link_libraries(bench_mouse PRIVATE trainmouse_mouse trainmouse_sim benchmark::benchmark)
target_compile_definitions(bench_mouse PRIVATE TRAINMOUSE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# Handles through SpscRing and FrameChannel against a mutex + condition_variable queue:
# throughput between two pinned threads and one-way latency.
add_executable(bench_ring bench_ring.cpp)
target_link_libraries(bench_ring PRIVATE trainmouse_core benchmark::benchmark)

# The tag camera: detection time with the ROI and full frame on one core, fix accuracy by
# range and speed on rendered passes.
add_executable(bench_tags bench_tags.cpp)
target_link_libraries(bench_tags PRIVATE trainmouse_tags trainmouse_sim)
target_compile_definitions(bench_tags PRIVATE TRAINMOUSE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# The recorder against the disk (real time at 315 MB/s, back to back against dd) and the replay's
# timing at rate 1 against the wall clock.
add_executable(bench_recording bench_recording.cpp)
target_link_libraries(bench_recording PRIVATE trainmouse_recording trainmouse_replay_source
                      Threads::Threads)
# The SfM module through the navigation step on rendered scenarios (yaw rate, heading, 3-sigma
# consistency, time per frame) beside the OpenCV findEssentialMat (RANSAC) + recoverPose
# baseline on the same features, and the repeatability of both over ten runs.
add_executable(bench_sfm bench_sfm.cpp)
target_link_libraries(bench_sfm PRIVATE trainmouse_pipeline trainmouse_sfm trainmouse_sim)
target_compile_definitions(bench_sfm PRIVATE TRAINMOUSE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
