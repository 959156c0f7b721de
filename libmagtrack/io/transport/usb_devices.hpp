// Internal: the USB half of list_devices() (usb_transport.cpp), so transports.cpp needs no libusb.
#pragma once

#include <cstdint>

#include "magtrack/transports.hpp"

namespace magtrack::detail {

// Appends the USB devices with this VID:PID to out.devices; a libusb failure goes to out.usb_error.
void list_usb_devices(std::uint16_t vid, std::uint16_t pid, DeviceList& out);

}  // namespace magtrack::detail
