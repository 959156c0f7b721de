// JSON parsing whose errors name the field (internal; the array and calibration files use it).
#pragma once

#include <nlohmann/json.hpp>

#include <string>

namespace magtrack::detail {

// Parses `text`, tracking where the parser is (e.g. "sensors[3].position_mm[1]") so that syntax errors
// and numbers that overflow a double (1e999, the only way to write an infinity in JSON) name their
// field. Throws magtrack::Error: "<field>: expected a finite number (value out of the range of a
// double)", "<field>: JSON parse error at byte N: ...".
nlohmann::json parse_json_naming_fields(const std::string& text);

}  // namespace magtrack::detail
