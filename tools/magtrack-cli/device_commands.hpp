// magtrack-cli subcommands that talk to a device: list, info, download, acquire, config (docs/cli.md).
//
// register_device_commands() adds them to the app; each runs from its CLI11 callback once the command
// line has parsed, and ends the program there with its exit code (0 ok, 1 runtime failure, 2 usage
// error), so main() needs nothing but this one call.
#pragma once

#include <CLI/CLI.hpp>

#include <string>

#include "source.hpp"

namespace magtrack::cli {

void register_device_commands(CLI::App& app);

// True when `spec` names a live device (usb..., tty:, /dev/..., tcp:, exec:, sim...; docs/devices.md).
bool is_device_spec(const std::string& spec);
// A live device as a source for track / stream / record: opened, identified, switched to binary frames
// and started (magtrack::DeviceStream; stopped again when the source is closed). Throws RuntimeFailure
// (track.hpp) saying what to do when the device cannot be opened or does not answer.
Source open_device_source(const std::string& spec);

}  // namespace magtrack::cli
