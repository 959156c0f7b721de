# Writes the live view's page (IN, tools/live/view.html) into a C++ source (OUT) as one raw string
# literal: the page is in the binary, nothing is read at run time.
file(READ "${IN}" page)
if(page MATCHES "\\)MAGTRACK_PAGE\"")
  message(FATAL_ERROR "${IN} contains the raw string's delimiter )MAGTRACK_PAGE\"")
endif()
file(WRITE "${OUT}" "// Generated from tools/live/view.html by tools/live/embed_page.cmake: do not edit.\n"
  "#include \"live_server.hpp\"\n\nnamespace magtrack::live {\n\nstd::string_view view_page() {\n"
  "  static constexpr std::string_view kPage = R\"MAGTRACK_PAGE(${page})MAGTRACK_PAGE\";\n  return kPage;\n}\n\n"
  "}  // namespace magtrack::live\n")
