# The Python package `magtrack` (pybind11): magtrack/__init__.py, the extension magtrack/_core and the
# type stubs, assembled in <build>/python so that PYTHONPATH=<build>/python imports it. The extension
# links libmagtrack statically (no LD_LIBRARY_PATH, no rpath to the build tree).
set(_pkg "${PROJECT_BINARY_DIR}/python/magtrack")

# NO_EXTRAS: no LTO and no strip in Release, so the module is compiled like the rest of the tree (and the
# static library it links was not built for LTO).
pybind11_add_module(magtrack_python MODULE NO_EXTRAS
  src/module.cpp src/common.cpp src/geometry_calibration.cpp src/fit.cpp src/session.cpp src/data.cpp)
target_link_libraries(magtrack_python PRIVATE magtrack::magtrack_static magtrack_warnings)
set_target_properties(magtrack_python PROPERTIES OUTPUT_NAME _core LIBRARY_OUTPUT_DIRECTORY "${_pkg}")

set(_py_files __init__.py __init__.pyi py.typed)
foreach(f ${_py_files})
  configure_file("${CMAKE_CURRENT_SOURCE_DIR}/magtrack/${f}" "${_pkg}/${f}" COPYONLY)
endforeach()

if(MAGTRACK_INSTALL)
  install(TARGETS magtrack_python LIBRARY DESTINATION "${MAGTRACK_PYTHON_INSTALL_DIR}/magtrack" COMPONENT python)
  list(TRANSFORM _py_files PREPEND "${CMAKE_CURRENT_SOURCE_DIR}/magtrack/" OUTPUT_VARIABLE _py_paths)
  install(FILES ${_py_paths} DESTINATION "${MAGTRACK_PYTHON_INSTALL_DIR}/magtrack" COMPONENT python)
endif()

# pytest suites, one ctest per file (label python), run from the source root with the built package.
if(MAGTRACK_BUILD_TESTS)
  if(NOT MAGTRACK_PYTHON_HAVE_PYTEST)
    message(STATUS "magtrack: pytest not found for ${Python3_EXECUTABLE}: the Python tests are not registered "
                   "(apt-get install python3-pytest)")
  else()
    set(_env "PYTHONPATH=${PROJECT_BINARY_DIR}/python" "MAGTRACK_BUILD_DIR=${PROJECT_BINARY_DIR}"
             "MAGTRACK_SOURCE_DIR=${PROJECT_SOURCE_DIR}" "CMAKE_COMMAND=${CMAKE_COMMAND}"
             "MAGTRACK_PYTHON_INSTALL_DIR=${MAGTRACK_PYTHON_INSTALL_DIR}")
    if(TARGET magtrack-cli)
      list(APPEND _env "MAGTRACK_CLI=$<TARGET_FILE:magtrack-cli>")
    endif()
    if(TARGET magtrack-calibrate)
      list(APPEND _env "MAGTRACK_CALIBRATE=$<TARGET_FILE:magtrack-calibrate>")
    endif()
    if(TARGET magtrack-fw-sim)
      list(APPEND _env "MAGTRACK_FW_SIM=$<TARGET_FILE:magtrack-fw-sim>")
    endif()
    file(GLOB _tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/tests/test_*.py")
    foreach(t ${_tests})
      get_filename_component(name "${t}" NAME_WE)
      add_test(NAME python_${name}
        COMMAND "${Python3_EXECUTABLE}" -m pytest -q -p no:cacheprovider "${t}"
        WORKING_DIRECTORY "${PROJECT_SOURCE_DIR}")
      set_tests_properties(python_${name} PROPERTIES LABELS python ENVIRONMENT "${_env}")
    endforeach()
    # The worked examples (examples/python/), run as a user would from the source root.
    foreach(example simulate_calibrate_track field_model_crosscheck)
      add_test(NAME python_example_${example}
        COMMAND "${Python3_EXECUTABLE}" "${PROJECT_SOURCE_DIR}/examples/python/${example}.py"
        WORKING_DIRECTORY "${PROJECT_SOURCE_DIR}")
      set_tests_properties(python_example_${example} PROPERTIES LABELS "python;examples" ENVIRONMENT "${_env}")
    endforeach()
  endif()
endif()
