# ctest driver: configure and build tests/consumer/subdir, which pulls magtrack in with add_subdirectory.
# It builds the consumer's own program and what that needs (the library, again: no objects are shared with
# the tree under test), with no build type: no optimisation and no debug information, since this checks
# that the targets and their usage requirements work from a parent project, not the code generation (the
# tree's own build does that). In Release it took 3 to 14 minutes; so it takes about a minute.
function(run)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  message(STATUS "$ ${ARGN}\n${out}${err}")
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "command failed (${rc}): ${ARGN}")
  endif()
endfunction()
file(REMOVE_RECURSE "${WORK_DIR}")
run(${CMAKE_COMMAND} -S "${CONSUMER_SOURCE_DIR}" -B "${WORK_DIR}" -G "${CMAKE_GENERATOR}"
    -DCMAKE_CXX_COMPILER=${CXX} -DMAGTRACK_SOURCE_DIR=${MAGTRACK_SOURCE_DIR} -DCMAKE_BUILD_TYPE=)
run(${CMAKE_COMMAND} --build "${WORK_DIR}" --parallel 2 --target consumer_subdir)
run("${WORK_DIR}/consumer_subdir")
