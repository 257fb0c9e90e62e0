# Benchmarks (Google Benchmark): speed and accuracy targets live here, not in timed unit tests.
find_package(benchmark REQUIRED)
add_executable(bench_simulator bench_simulator.cpp)
target_link_libraries(bench_simulator PRIVATE trainmouse_core trainmouse_sim benchmark::benchmark)
target_compile_definitions(bench_simulator PRIVATE TRAINMOUSE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
