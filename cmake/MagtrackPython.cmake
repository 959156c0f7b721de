# The Python module's dependencies (python/): an interpreter that has numpy, its headers, and pybind11.
# Called before option(MAGTRACK_BUILD_PYTHON) so the option defaults to ON exactly when they are found.
# Sets MAGTRACK_PYTHON_DEPS_FOUND, MAGTRACK_PYTHON_MISSING (the Debian packages to install) and
# MAGTRACK_PYTHON_HAVE_PYTEST.
#
# Which interpreter: Python3_EXECUTABLE when given; otherwise the first of /usr/bin/python3 and the
# python3 on PATH that can import numpy. Debian's is tried first because pybind11-dev and python3-numpy
# are built for it; a pyenv or venv python3 earlier on PATH often has no numpy.

function(_magtrack_python_imports exe module out)
  execute_process(COMMAND "${exe}" -c "import ${module}" RESULT_VARIABLE rc OUTPUT_QUIET ERROR_QUIET)
  if(rc EQUAL 0)
    set(${out} ON PARENT_SCOPE)
  else()
    set(${out} OFF PARENT_SCOPE)
  endif()
endfunction()

set(MAGTRACK_PYTHON_DEPS_FOUND OFF)
set(MAGTRACK_PYTHON_MISSING "")
set(MAGTRACK_PYTHON_HAVE_PYTEST OFF)

if(NOT Python3_EXECUTABLE)
  find_program(_magtrack_path_python3 NAMES python3 NO_CACHE)
  foreach(candidate /usr/bin/python3 ${_magtrack_path_python3})
    if(EXISTS "${candidate}")
      _magtrack_python_imports("${candidate}" numpy _has_numpy)
      if(_has_numpy)
        set(Python3_EXECUTABLE "${candidate}" CACHE FILEPATH "The Python interpreter of the magtrack module")
        break()
      endif()
    endif()
  endforeach()
endif()

if(NOT Python3_EXECUTABLE)
  set(MAGTRACK_PYTHON_MISSING "python3 python3-dev python3-numpy")
else()
  find_package(Python3 3.8 COMPONENTS Interpreter Development.Module NumPy QUIET)
  if(NOT Python3_FOUND)
    set(MAGTRACK_PYTHON_MISSING "python3-dev python3-numpy (for ${Python3_EXECUTABLE})")
  else()
    find_package(pybind11 2.6 CONFIG QUIET)
    if(NOT pybind11_FOUND)
      set(MAGTRACK_PYTHON_MISSING "pybind11-dev")
    else()
      set(MAGTRACK_PYTHON_DEPS_FOUND ON)
      _magtrack_python_imports("${Python3_EXECUTABLE}" pytest MAGTRACK_PYTHON_HAVE_PYTEST)
    endif()
  endif()
endif()

# Where `cmake --install` puts the package, relative to the prefix: the interpreter's own scheme for
# that prefix. Debian's python3 (scheme posix_local) searches <prefix>/lib/python3.X/dist-packages for
# /usr/local; elsewhere it is the upstream lib/python3.X/site-packages.
if(MAGTRACK_PYTHON_DEPS_FOUND AND NOT MAGTRACK_PYTHON_INSTALL_DIR)
  execute_process(
    COMMAND "${Python3_EXECUTABLE}" -c
      "import sysconfig; v = sysconfig.get_python_version(); print(('lib/python%s/dist-packages' if getattr(sysconfig, 'get_default_scheme', lambda: '')() == 'posix_local' else 'lib/python%s/site-packages') % v)"
    OUTPUT_VARIABLE _magtrack_py_dir OUTPUT_STRIP_TRAILING_WHITESPACE)
  set(MAGTRACK_PYTHON_INSTALL_DIR "${_magtrack_py_dir}" CACHE STRING
    "Where cmake --install puts the magtrack Python package, relative to the prefix")
endif()
