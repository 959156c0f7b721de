// magtrack-cli subcommands that talk to a device: list, info, download, acquire, config (docs/cli.md).
//
// register_device_commands() adds them to the app; each runs from its CLI11 callback once the command
// line has parsed, and ends the program there with its exit code (0 ok, 1 runtime failure, 2 usage
// error), so main() needs nothing but this one call.
#pragma once

#include <CLI/CLI.hpp>

#include <string>


namespace magtrack::cli {

void register_device_commands(CLI::App& app);

}  // namespace magtrack::cli
