# Benchmarks (Google Benchmark): one executable per *_bench.cpp. Build the 'release' preset and run
# e.g. build/release/bench/fit_bench --benchmark_repetitions=10 --benchmark_report_aggregates_only=true
file(GLOB benches CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*_bench.cpp")
foreach(b ${benches})
  get_filename_component(name "${b}" NAME_WE)
  add_executable(${name} "${b}")
  target_link_libraries(${name} PRIVATE magtrack::magtrack_static magtrack_warnings magtrack_test_debug_info
    benchmark::benchmark_main fmt::fmt)
endforeach()

# The C++ side of bench/compare_scipy.py (not a Google Benchmark: it fits a frame file and prints results).
add_executable(fit_frames fit_frames.cpp)
target_link_libraries(fit_frames PRIVATE magtrack::magtrack_static magtrack_warnings magtrack_test_debug_info)

# The C++ side of bench/compare_nelder_mead.py: one synthetic calibration set, its truth and magtrack's result.
add_executable(calibration_set calibration_set.cpp)
target_link_libraries(calibration_set PRIVATE magtrack::magtrack_static magtrack_warnings magtrack_test_debug_info fmt::fmt)
