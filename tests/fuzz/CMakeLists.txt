# libFuzzer targets. Built only when MAGTRACK_FUZZ is ON and the compiler is clang (needs
# -fsanitize=fuzzer; Debian: clang-14 and libclang-rt-14-dev). The decoder's source is compiled into the
# fuzzer itself, instrumented, so it needs none of libmagtrack's other dependencies.
#
# Standalone, without the rest of the tree:
#   cmake -S tests/fuzz -B build/fuzz -G Ninja -DCMAKE_CXX_COMPILER=clang++-14 && cmake --build build/fuzz
#   build/fuzz/frame_decoder_fuzz -max_total_time=18 tests/fuzz/corpus
#   build/fuzz/recording_reader_fuzz -max_total_time=18 tests/fuzz/corpus-recording
# ctest -L fuzz runs each target for MAGTRACK_FUZZ_SECONDS (18) from its seed corpus (tests/fuzz/corpus
# for the decoder and the calibration image, tests/fuzz/corpus-recording for the recording reader): the
# three together take under 60 s with start-up.
if(CMAKE_CURRENT_SOURCE_DIR STREQUAL CMAKE_SOURCE_DIR)
  cmake_minimum_required(VERSION 3.22)
  project(magtrack_fuzz LANGUAGES CXX)
  get_filename_component(MAGTRACK_ROOT "${CMAKE_CURRENT_SOURCE_DIR}/../.." ABSOLUTE)
  set(CMAKE_CXX_STANDARD 20)
  set(CMAKE_CXX_STANDARD_REQUIRED ON)
  set(CMAKE_CXX_EXTENSIONS OFF)
  enable_testing()
else()
  set(MAGTRACK_ROOT "${PROJECT_SOURCE_DIR}")
endif()

if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(WARNING "magtrack: fuzz targets need clang (libFuzzer), not ${CMAKE_CXX_COMPILER_ID}; skipped. "
                  "Configure with -DCMAKE_CXX_COMPILER=clang++-14 (Debian: clang-14 libclang-rt-14-dev)")
  return()
endif()

set(MAGTRACK_FUZZ_SECONDS 18 CACHE STRING "Seconds that each fuzz test runs under ctest")
set(_fuzz_flags -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)

# magtrack_add_fuzzer(<name> <corpus dir> <sources...>): <name>.cpp defines LLVMFuzzerTestOneInput.
function(magtrack_add_fuzzer name corpus)
  add_executable(${name} ${name}.cpp ${ARGN})
  target_include_directories(${name} PRIVATE "${MAGTRACK_ROOT}/libmagtrack/core/include" "${MAGTRACK_ROOT}/libmagtrack/io/include"
    "${MAGTRACK_ROOT}/libmagtrack/io")
  target_compile_features(${name} PRIVATE cxx_std_20)
  target_compile_options(${name} PRIVATE ${_fuzz_flags} -g -O1)
  target_link_options(${name} PRIVATE ${_fuzz_flags})
  if(TARGET magtrack_warnings)
    target_link_libraries(${name} PRIVATE magtrack_warnings)
  endif()
  set(work "${CMAKE_CURRENT_BINARY_DIR}/${name}-corpus")
  file(MAKE_DIRECTORY "${work}")
  # The first directory collects new inputs; the seed corpus is read only.
  add_test(NAME fuzz_${name}
    COMMAND ${name} -max_total_time=${MAGTRACK_FUZZ_SECONDS} -seed=1 -timeout=10 -rss_limit_mb=2048
      -print_final_stats=1 -artifact_prefix=${CMAKE_CURRENT_BINARY_DIR}/${name}-
      "${work}" "${CMAKE_CURRENT_SOURCE_DIR}/${corpus}")
  math(EXPR timeout "${MAGTRACK_FUZZ_SECONDS} + 120")
  set_tests_properties(fuzz_${name} PROPERTIES LABELS "fuzz" TIMEOUT ${timeout})
endfunction()

magtrack_add_fuzzer(frame_decoder_fuzz corpus "${MAGTRACK_ROOT}/libmagtrack/core/wire/frame_decoder.cpp")
magtrack_add_fuzzer(cal_image_fuzz corpus)
magtrack_add_fuzzer(recording_reader_fuzz corpus-recording "${MAGTRACK_ROOT}/libmagtrack/io/recording/recording_reader.cpp"
  "${MAGTRACK_ROOT}/libmagtrack/io/recording/recording_replay.cpp")
