# Compiler requirements and the warning set shared by every host target of the project.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 11)
  message(FATAL_ERROR "magtrack needs C++20: GCC >= 11 or Clang >= 14 (found ${CMAKE_CXX_COMPILER_ID} "
                      "${CMAKE_CXX_COMPILER_VERSION}). On Debian 12: apt-get install g++")
elseif(CMAKE_CXX_COMPILER_ID MATCHES "Clang" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 14)
  message(FATAL_ERROR "magtrack needs C++20: Clang >= 14 (found ${CMAKE_CXX_COMPILER_VERSION}). "
                      "On Debian 12: apt-get install clang")
elseif(NOT CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  message(WARNING "magtrack is tested with GCC and Clang only; ${CMAKE_CXX_COMPILER_ID} is unsupported")
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

# Warnings for the project's own targets. Third-party headers come in as SYSTEM includes (imported
# targets), so -Wconversion and friends judge only our code.
add_library(magtrack_warnings INTERFACE)
target_compile_options(magtrack_warnings INTERFACE
  -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wsign-conversion -Wnon-virtual-dtor
  -Wold-style-cast -Woverloaded-virtual -Wdouble-promotion -Wformat=2
  $<$<BOOL:${MAGTRACK_WERROR}>:-Werror>)
# GCC 12 at -O3 reports -Wrestrict inside libstdc++ for `"literal" + std::string` (GCC bug 105329, a
# false positive in its own headers): off for GCC 12, so the Release build is clean with -Werror.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_GREATER_EQUAL 12
   AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
  target_compile_options(magtrack_warnings INTERFACE -Wno-restrict)
endif()

if(MAGTRACK_SANITIZE)
  # GCC's flow-based -Wmaybe-uninitialized sees the sanitizers' instrumentation at -O1 and reports
  # libstdc++'s own std::regex state (std::function members of _StateT) as maybe uninitialised. The
  # default preset (-O2, -Werror, no instrumentation) keeps the warning on for all the same code.
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    target_compile_options(magtrack_warnings INTERFACE -Wno-maybe-uninitialized)
  endif()
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

# The linker: mold where it is installed (scripts/setup-deps.sh installs it). The tree links executables
# of 100 MB and more (static Ceres, debug info); GNU ld takes 3 to 6 s for each, mold under 1.
# MAGTRACK_LINKER=default keeps the compiler's own choice.
set(MAGTRACK_LINKER "auto" CACHE STRING "Linker for the host targets: auto (mold when found), mold, default")
set_property(CACHE MAGTRACK_LINKER PROPERTY STRINGS auto mold default)
if(MAGTRACK_LINKER STREQUAL "auto" OR MAGTRACK_LINKER STREQUAL "mold")
  find_program(MAGTRACK_MOLD mold)
  if(MAGTRACK_MOLD AND (CMAKE_CXX_COMPILER_ID STREQUAL "Clang" OR CMAKE_CXX_COMPILER_VERSION VERSION_GREATER_EQUAL 12))
    add_link_options(-fuse-ld=mold)
  elseif(MAGTRACK_LINKER STREQUAL "mold")
    message(FATAL_ERROR "magtrack: MAGTRACK_LINKER=mold, but mold was not found or the compiler cannot use it "
                        "(GCC >= 12 or Clang). Install the Debian package: apt-get install mold")
  endif()
elseif(NOT MAGTRACK_LINKER STREQUAL "default")
  message(FATAL_ERROR "magtrack: MAGTRACK_LINKER is '${MAGTRACK_LINKER}': use auto, mold or default")
endif()

# Debug information of the code nobody steps through: the tests, benchmarks and examples get line tables
# only (-g1: backtraces and sanitizer reports keep file and line) where the build type has debug info.
# Full -g there costs a third more compile time and five times the object size. The library and the tools
# keep the build type's level. MAGTRACK_TEST_DEBUG_INFO=full gives the tests full debug information.
set(MAGTRACK_TEST_DEBUG_INFO "lines" CACHE STRING "Debug information in tests, benchmarks, examples: lines (-g1) or full")
set_property(CACHE MAGTRACK_TEST_DEBUG_INFO PROPERTY STRINGS lines full)
if(NOT MAGTRACK_TEST_DEBUG_INFO MATCHES "^(lines|full)$")
  message(FATAL_ERROR "magtrack: MAGTRACK_TEST_DEBUG_INFO is '${MAGTRACK_TEST_DEBUG_INFO}': use lines or full")
endif()
add_library(magtrack_test_debug_info INTERFACE)
if(MAGTRACK_TEST_DEBUG_INFO STREQUAL "lines")
  # After the build type's -g on the command line, so it wins; nothing where the build type has none.
  target_compile_options(magtrack_test_debug_info INTERFACE $<$<CONFIG:Debug,RelWithDebInfo>:-g1>)
endif()
