# Tests: one GoogleTest executable per folder, which is also the ctest label; ctest lists every test by its
# GoogleTest name (gtest_discover_tests) and runs each in a process of its own.
#   unit/         fast, one concept each                      (ctest -L unit;        unit_tests)
#   integration/  several stages or tools end to end          (ctest -L integration; integration_tests)
#   slow/         statistical runs (thousands of fits)        (ctest -L slow;        slow_tests)
# One executable per label rather than per file: about 60 links of 100 MB executables were 190 s of the
# build's 1400 s of CPU time (docs/ci.md). Test names are unique across a folder (the link fails otherwise).
# Firmware tests live beside the firmware (firmware/tests, label 'firmware').
include(GoogleTest)

add_library(magtrack_test_support INTERFACE)
target_include_directories(magtrack_test_support INTERFACE "${CMAKE_CURRENT_SOURCE_DIR}/support")
target_compile_definitions(magtrack_test_support INTERFACE
  MAGTRACK_SOURCE_DIR="${PROJECT_SOURCE_DIR}" MAGTRACK_BINARY_DIR="${PROJECT_BINARY_DIR}")
target_link_libraries(magtrack_test_support INTERFACE magtrack_test_debug_info)

# magtrack_add_gtest_suite(<label> SOURCES ... [LIBS ...]): the executable <label>_tests. (Precompiled
# headers were tried: GoogleTest, Eigen and the public API precompiled made each test file 5 to 35 %
# slower to compile, not faster: loading a 300 MB header costs more than it saves.)
function(magtrack_add_gtest_suite label)
  cmake_parse_arguments(_t "" "" "SOURCES;LIBS" ${ARGN})
  set(target ${label}_tests)
  add_executable(${target} ${_t_SOURCES} "${CMAKE_CURRENT_SOURCE_DIR}/support/allocation_counter.cpp")
  target_link_libraries(${target} PRIVATE magtrack::magtrack_static magtrack_warnings magtrack_test_support
    GTest::gmock GTest::gtest_main ${_t_LIBS})
  gtest_discover_tests(${target} PROPERTIES LABELS "${label}" DISCOVERY_TIMEOUT 60)
endfunction()

# The slow label's statistics run in the default preset only (the asan preset leaves the label out), so the
# sanitizer build does not compile them.
set(_labels unit integration slow)
if(MAGTRACK_SANITIZE)
  list(REMOVE_ITEM _labels slow)
endif()
foreach(label ${_labels})
  file(GLOB _sources CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/${label}/*_test.cpp")
  # The tools' shared SVG drawing (tools/common/svg_plot) is unit-tested with the library.
  if(label STREQUAL "unit" AND TARGET magtrack_svg_plot)
    list(APPEND _sources "${CMAKE_CURRENT_SOURCE_DIR}/tools/svg_plot_test.cpp")
  endif()
  magtrack_add_gtest_suite(${label} SOURCES ${_sources} LIBS fmt::fmt nlohmann_json::nlohmann_json)
endforeach()
if(TARGET magtrack_svg_plot)
  target_link_libraries(unit_tests PRIVATE magtrack_svg_plot)
endif()

# The live view's server (tools/live) and magtrack-cli's view / track --serve.
if(TARGET magtrack_live)
  target_link_libraries(integration_tests PRIVATE magtrack_live)
endif()
# The live view in a real browser (headless Chromium driven by Selenium; skipped without Chromium). Its
# screenshot is the test's artefact: tests/browser/live_view.png in the build tree.
if(TARGET magtrack-cli AND NOT MAGTRACK_SANITIZE)
  find_program(MAGTRACK_SYSTEM_PYTHON3 NAMES python3 PATHS /usr/bin NO_DEFAULT_PATH)
  find_program(MAGTRACK_SYSTEM_PYTHON3 NAMES python3)
  if(MAGTRACK_SYSTEM_PYTHON3)
    add_test(NAME browser_live_view
      COMMAND ${MAGTRACK_SYSTEM_PYTHON3} ${CMAKE_CURRENT_SOURCE_DIR}/browser/live_view_test.py
        --cli $<TARGET_FILE:magtrack-cli> --artefacts ${CMAKE_CURRENT_BINARY_DIR}/browser)
    set_tests_properties(browser_live_view PROPERTIES LABELS "integration;browser" SKIP_RETURN_CODE 77 TIMEOUT 300)
  endif()
endif()

# The pictures (plot, plan --format svg, the calibration report), parsed with Python's xml.etree.
if(TARGET magtrack-cli AND TARGET magtrack-calibrate)
  find_program(MAGTRACK_SYSTEM_PYTHON3 NAMES python3 PATHS /usr/bin NO_DEFAULT_PATH)
  find_program(MAGTRACK_SYSTEM_PYTHON3 NAMES python3)
  if(MAGTRACK_SYSTEM_PYTHON3)
    add_test(NAME integration_plots
      COMMAND ${MAGTRACK_SYSTEM_PYTHON3} ${CMAKE_CURRENT_SOURCE_DIR}/plots/check_plots.py
        --cli $<TARGET_FILE:magtrack-cli> --calibrate $<TARGET_FILE:magtrack-calibrate>)
    set_tests_properties(integration_plots PROPERTIES LABELS "integration" TIMEOUT 600)
  endif()
endif()

# The tests that run the tools, the simulated device (sim: transport, magtrack-fw-sim) or the simulated USB
# bus (magtrack-usb-sim; the test says it is skipped where umockdev was not found) need them built first.
foreach(t unit_tests integration_tests)
  foreach(program magtrack-cli magtrack-calibrate magtrack-fw-sim)
    if(TARGET ${program})
      add_dependencies(${t} ${program})
    endif()
  endforeach()
endforeach()
set(_usb_sim "")
if(TARGET magtrack-usb-sim)
  set(_usb_sim "$<TARGET_FILE:magtrack-usb-sim>")
  add_dependencies(integration_tests magtrack-usb-sim)
endif()
# A definition of its own for the one source file that names the program.
set_property(SOURCE "${CMAKE_CURRENT_SOURCE_DIR}/integration/usb_umockdev_test.cpp" TARGET_DIRECTORY integration_tests
  APPEND PROPERTY COMPILE_DEFINITIONS "MAGTRACK_USB_SIM=\"${_usb_sim}\"")

# The libraries' boundaries (libmagtrack/CMakeLists.txt): probes compiled as a source of core or of the
# I/O library is (the objects' usage requirements, their private include folder and libraries). The
# allowed ones are part of the build; the forbidden ones are built by the tests and must fail because
# the header they name is not found (the regex names it: any other missing file does not pass).
function(magtrack_layer_probe name objects)
  cmake_parse_arguments(_p "" "REFUSES" "" ${ARGN})
  set(target magtrack_layer_probe_${name})
  if(_p_REFUSES)
    add_library(${target} OBJECT EXCLUDE_FROM_ALL layers/${name}.cpp)
  else()
    add_library(${target} OBJECT layers/${name}.cpp)
  endif()
  get_target_property(private_include ${objects} MAGTRACK_PRIVATE_INCLUDE)
  get_target_property(private_libs ${objects} MAGTRACK_PRIVATE_LIBS)
  target_include_directories(${target} PRIVATE "${private_include}")
  target_link_libraries(${target} PRIVATE ${objects} ${private_libs} magtrack_warnings)
  if(_p_REFUSES)
    add_test(NAME unit_layer_${name}_is_refused
      COMMAND "${CMAKE_COMMAND}" --build "${CMAKE_BINARY_DIR}" --target ${target})
    string(REPLACE "." "\\." header_regex "${_p_REFUSES}")
    # Serial: it runs the build tool in the build tree.
    set_tests_properties(unit_layer_${name}_is_refused PROPERTIES
      PASS_REGULAR_EXPRESSION "${header_regex}: (No such file or directory|file not found)" RUN_SERIAL TRUE LABELS unit)
  endif()
endfunction()
magtrack_layer_probe(core_sees_core magtrack_core_objects)
magtrack_layer_probe(io_sees_everything_public magtrack_magtrack_objects)
magtrack_layer_probe(core_includes_io magtrack_core_objects REFUSES magtrack/session.hpp)
magtrack_layer_probe(core_includes_io_internal magtrack_core_objects REFUSES recording/recording_format.hpp)
magtrack_layer_probe(io_includes_core_internal magtrack_magtrack_objects REFUSES base/json_parse.hpp)

# The shared libraries export the public API only (hidden visibility, MAGTRACK_EXPORT).
if(NOT MAGTRACK_SANITIZE)
  add_test(NAME integration_exported_symbols
    COMMAND ${CMAKE_COMMAND} -DCORE=$<TARGET_FILE:magtrack_core_shared> -DIO=$<TARGET_FILE:magtrack_shared>
      -DNM=${CMAKE_NM} -DREADELF=${CMAKE_READELF} -P ${CMAKE_CURRENT_SOURCE_DIR}/check_exports.cmake)
  set_tests_properties(integration_exported_symbols PROPERTIES LABELS "integration")
endif()

# The example programs (examples/), run as a user would: the Session one from the source root.
if(TARGET example_track_simulated)
  add_test(NAME example_track_simulated COMMAND example_track_simulated WORKING_DIRECTORY "${PROJECT_SOURCE_DIR}")
  add_test(NAME example_fit_frame COMMAND example_fit_frame)
  add_test(NAME example_calibrate COMMAND example_calibrate --simulate "${CMAKE_CURRENT_BINARY_DIR}/example-calibration.json")
  # The example never replaces an existing file (save_calibration's default): the last run's goes first.
  add_test(NAME example_calibrate_clean COMMAND ${CMAKE_COMMAND} -E rm -f "${CMAKE_CURRENT_BINARY_DIR}/example-calibration.json")
  set_tests_properties(example_calibrate_clean PROPERTIES FIXTURES_SETUP example_calibration_file LABELS "examples")
  set_tests_properties(example_calibrate PROPERTIES FIXTURES_REQUIRED example_calibration_file)
  add_test(NAME example_track_source COMMAND example_track_source "sim:--scene paper-circle --seed 2" 50)
  # The first ```cpp block of README.md is examples/track_simulated.cpp, verbatim.
  add_test(NAME example_readme_block
    COMMAND ${CMAKE_COMMAND} -DREADME=${PROJECT_SOURCE_DIR}/README.md
      -DEXAMPLE=${PROJECT_SOURCE_DIR}/examples/track_simulated.cpp -P ${CMAKE_CURRENT_SOURCE_DIR}/check_readme_example.cmake)
  set_tests_properties(example_track_simulated example_fit_frame example_calibrate example_track_source
    example_readme_block PROPERTIES LABELS "examples")
  if(TARGET magtrack-fw-sim)
    set_tests_properties(example_track_source PROPERTIES ENVIRONMENT "MAGTRACK_FW_SIM=$<TARGET_FILE:magtrack-fw-sim>")
    add_dependencies(example_track_source magtrack-fw-sim)
  endif()
endif()

if(MAGTRACK_INSTALL AND NOT MAGTRACK_SANITIZE)
  # Installs the project into a scratch prefix, then configures and builds tests/consumer against it
  # with find_package(magtrack CONFIG) and pkg-config, and runs the result.
  add_test(NAME integration_install_consumer
    COMMAND ${CMAKE_COMMAND}
      -DMAGTRACK_BINARY_DIR=${PROJECT_BINARY_DIR}
      -DCONSUMER_SOURCE_DIR=${CMAKE_CURRENT_SOURCE_DIR}/consumer
      -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer-check
      -DCMAKE_GENERATOR=${CMAKE_GENERATOR}
      -DCXX=${CMAKE_CXX_COMPILER}
      -DWITH_TOOLS=${MAGTRACK_BUILD_TOOLS}
      -DEXAMPLES_SOURCE_DIR=${PROJECT_SOURCE_DIR}/examples
      -DSOURCE_ROOT=${PROJECT_SOURCE_DIR}
      -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/check_consumer.cmake)
  # COST: the longest tests start first, so that on two cores the run does not end on one of them alone
  # (ctest orders by cost; a fresh tree has no measured costs yet).
  set_tests_properties(integration_install_consumer PROPERTIES LABELS "integration" TIMEOUT 600 COST 60)

  # add_subdirectory() use without installing: the library targets only, no tests or install rules. It
  # compiles the library again, unoptimised (check_subdir.cmake): a minute or two beside other tests.
  add_test(NAME integration_add_subdirectory_consumer
    COMMAND ${CMAKE_COMMAND}
      -DMAGTRACK_SOURCE_DIR=${PROJECT_SOURCE_DIR}
      -DCONSUMER_SOURCE_DIR=${CMAKE_CURRENT_SOURCE_DIR}/consumer/subdir
      -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/subdir-check
      -DCMAKE_GENERATOR=${CMAKE_GENERATOR}
      -DCXX=${CMAKE_CXX_COMPILER}
      -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/check_subdir.cmake)
  set_tests_properties(integration_add_subdirectory_consumer PROPERTIES LABELS "integration;slow" TIMEOUT 900 COST 200)
endif()

# Every marked shell block of README.md and docs/*.md, run as written on the virtual device, and the
# output the docs show checked (tests/docs/run_doc_blocks.py; the convention: docs/doc-tests.md). One
# test per document, so they run in parallel and a failure names the document.
if(TARGET magtrack-cli AND TARGET magtrack-calibrate AND TARGET magtrack-fw-sim AND NOT MAGTRACK_SANITIZE)
  find_program(MAGTRACK_PYTHON3 NAMES python3 PATHS /usr/bin NO_DEFAULT_PATH)
  find_program(MAGTRACK_PYTHON3 NAMES python3)
  if(MAGTRACK_PYTHON3)
    set(_runner "${CMAKE_CURRENT_SOURCE_DIR}/docs/run_doc_blocks.py")
    add_test(NAME docs_runner_self_test COMMAND ${MAGTRACK_PYTHON3} ${_runner} --self-test)
    set_tests_properties(docs_runner_self_test PROPERTIES LABELS "docs;integration")
    # docs/architecture.md's map of every folder and library file, true to the tree.
    add_test(NAME docs_architecture_map
      COMMAND ${MAGTRACK_PYTHON3} ${CMAKE_CURRENT_SOURCE_DIR}/docs/check_architecture.py ${PROJECT_SOURCE_DIR})
    set_tests_properties(docs_architecture_map PROPERTIES LABELS "docs;unit")
    file(GLOB _docs CONFIGURE_DEPENDS "${PROJECT_SOURCE_DIR}/docs/*.md")
    foreach(doc "${PROJECT_SOURCE_DIR}/README.md" ${_docs})
      get_filename_component(_name "${doc}" NAME_WE)
      # build/default: the docs name the default preset's tree (docs/python.md's PYTHONPATH); python3 on
      # PATH is the interpreter the Python module was built for.
      set(_python_path)
      if(MAGTRACK_BUILD_PYTHON AND Python3_EXECUTABLE)
        get_filename_component(_python_dir "${Python3_EXECUTABLE}" DIRECTORY)
        set(_python_path --path "${_python_dir}")
      endif()
      add_test(NAME docs_${_name}
        COMMAND ${MAGTRACK_PYTHON3} ${_runner} --source-dir ${PROJECT_SOURCE_DIR}
          --path $<TARGET_FILE_DIR:magtrack-cli> --path $<TARGET_FILE_DIR:magtrack-calibrate>
          --path $<TARGET_FILE_DIR:magtrack-fw-sim> ${_python_path} --link build/default=${PROJECT_BINARY_DIR}
          --env MAGTRACK_FW_SIM=$<TARGET_FILE:magtrack-fw-sim> "${doc}")
      set_tests_properties(docs_${_name} PROPERTIES LABELS "docs;integration" TIMEOUT 600 COST 20)
    endforeach()
  else()
    message(STATUS "magtrack: the docs tests need python3 (not found): not added")
  endif()
endif()
