// JSON parsing whose errors name the field (json_parse.hpp).
#include "json_parse.hpp"

#include <fmt/format.h>

#include <vector>

#include "magtrack/error.hpp"
#include "magtrack/files.hpp"

namespace magtrack::detail {

nlohmann::json parse_json_naming_fields(const std::string& text) {
  // Track where the parser is (e.g. "sensors[3].position_mm[1]") so that syntax errors and numbers that
  // overflow a double (1e999, the only way to write an infinity in JSON) name their field too.
  struct Level {
    bool array = false;
    std::size_t index = 0;
    std::string key;
  };
  std::vector<Level> path;
  const auto parse_position = [&path] {
    std::string w;
    for (const Level& l : path) {
      if (l.array) w += fmt::format("[{}]", l.index);
      else if (!l.key.empty()) w += (w.empty() ? "" : ".") + printable(l.key, 60);  // the file's text
    }
    return w;
  };
  const auto completed_value = [&path] {
    if (!path.empty() && path.back().array) ++path.back().index;
  };
  const nlohmann::json::parser_callback_t track = [&](int, nlohmann::json::parse_event_t event, nlohmann::json& parsed) {
    switch (event) {
      case nlohmann::json::parse_event_t::object_start: path.push_back({false, 0, {}}); break;
      case nlohmann::json::parse_event_t::array_start: path.push_back({true, 0, {}}); break;
      case nlohmann::json::parse_event_t::key:
        if (!path.empty()) path.back().key = parsed.get<std::string>();
        break;
      case nlohmann::json::parse_event_t::object_end:
      case nlohmann::json::parse_event_t::array_end:
        if (!path.empty()) path.pop_back();
        completed_value();
        break;
      case nlohmann::json::parse_event_t::value: completed_value(); break;
    }
    return true;
  };
  nlohmann::json doc;
  try {
    doc = nlohmann::json::parse(text, track);
  } catch (const nlohmann::json::parse_error& e) {
    const std::string w = parse_position();
    throw Error(fmt::format("{}{}JSON parse error at byte {}: {}", w, w.empty() ? "" : ": ", e.byte, e.what()));
  } catch (const nlohmann::json::out_of_range&) {
    throw Error(fmt::format("{}: expected a finite number (value out of the range of a double)", parse_position()));
  } catch (const nlohmann::json::exception& e) {
    throw Error(fmt::format("JSON error: {}", e.what()));
  }
  return doc;
}

}  // namespace magtrack::detail
