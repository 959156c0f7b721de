# Install and export rules (top-level builds only): libraries, headers, tools, CMake package,
# pkg-config file and the udev rule for non-root USB access.
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

set(MAGTRACK_CMAKE_DIR "${CMAKE_INSTALL_LIBDIR}/cmake/magtrack")

# Two export sets: the shared libraries need only Eigen from a user (their other dependencies are inside
# them); the static ones carry Ceres, fmt, nlohmann_json, libusb and Threads along, so the package config
# looks for those only to offer the static targets (magtrackConfig.cmake.in).
install(TARGETS magtrack_core_shared magtrack_shared
  EXPORT magtrackTargets
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR}
  INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(TARGETS magtrack_core_static magtrack_static
  EXPORT magtrackStaticTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(DIRECTORY "${PROJECT_SOURCE_DIR}/libmagtrack/core/include/magtrack" "${PROJECT_SOURCE_DIR}/libmagtrack/io/include/magtrack"
  DESTINATION ${CMAKE_INSTALL_INCLUDEDIR} FILES_MATCHING PATTERN "*.hpp")
install(FILES "${PROJECT_BINARY_DIR}/generated/magtrack/version.hpp"
  DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/magtrack)

install(EXPORT magtrackTargets NAMESPACE magtrack:: DESTINATION ${MAGTRACK_CMAKE_DIR})
install(EXPORT magtrackStaticTargets NAMESPACE magtrack:: DESTINATION ${MAGTRACK_CMAKE_DIR})
configure_package_config_file(cmake/magtrackConfig.cmake.in
  "${PROJECT_BINARY_DIR}/magtrackConfig.cmake" INSTALL_DESTINATION ${MAGTRACK_CMAKE_DIR})
write_basic_package_version_file("${PROJECT_BINARY_DIR}/magtrackConfigVersion.cmake"
  COMPATIBILITY SameMinorVersion)
install(FILES "${PROJECT_BINARY_DIR}/magtrackConfig.cmake" "${PROJECT_BINARY_DIR}/magtrackConfigVersion.cmake"
  DESTINATION ${MAGTRACK_CMAKE_DIR})

# pkg-config: absolute paths when the install dirs are relative to the prefix.
if(IS_ABSOLUTE "${CMAKE_INSTALL_LIBDIR}")
  set(MAGTRACK_PC_LIBDIR "${CMAKE_INSTALL_LIBDIR}")
else()
  set(MAGTRACK_PC_LIBDIR "\${exec_prefix}/${CMAKE_INSTALL_LIBDIR}")
endif()
if(IS_ABSOLUTE "${CMAKE_INSTALL_INCLUDEDIR}")
  set(MAGTRACK_PC_INCLUDEDIR "${CMAKE_INSTALL_INCLUDEDIR}")
else()
  set(MAGTRACK_PC_INCLUDEDIR "\${prefix}/${CMAKE_INSTALL_INCLUDEDIR}")
endif()
configure_file(cmake/magtrack.pc.in "${PROJECT_BINARY_DIR}/magtrack.pc" @ONLY)
configure_file(cmake/magtrack-core.pc.in "${PROJECT_BINARY_DIR}/magtrack-core.pc" @ONLY)
install(FILES "${PROJECT_BINARY_DIR}/magtrack.pc" "${PROJECT_BINARY_DIR}/magtrack-core.pc"
  DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)

# udev rule: lets members of 'plugdev' (and the logged-in seat user) open the device without root.
install(FILES "${PROJECT_SOURCE_DIR}/packaging/udev/70-magtrack.rules"
  DESTINATION ${CMAKE_INSTALL_LIBDIR}/udev/rules.d)
