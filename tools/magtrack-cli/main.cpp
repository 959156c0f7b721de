// magtrack-cli: device listing, streaming, recording and tracking from the command line.
#include <CLI/CLI.hpp>
#include <fmt/core.h>

#include "magtrack/version.hpp"

int main(int argc, char** argv) {
  CLI::App app{"magtrack-cli: track a permanent magnet with a magnetometer array"};
  app.set_version_flag("--version", std::string("magtrack-cli ") + magtrack::library_version());
  app.require_subcommand(1);
  CLI11_PARSE(app, argc, argv);
  return 0;
}
