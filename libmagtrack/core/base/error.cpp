// name_options (magtrack/error.hpp): the front ends' names for the option fields in messages.
#include "magtrack/error.hpp"

#include <cctype>

namespace magtrack {

namespace {

bool identifier_char(char c) { return std::isalnum(static_cast<unsigned char>(c)) != 0 || c == '_'; }

// The entry of `names` whose field starts at message[at] as a whole token; nullptr when none does.
const OptionName* field_at(std::string_view message, std::size_t at, std::span<const OptionName> names) {
  if (at > 0 && (identifier_char(message[at - 1]) || message[at - 1] == ':')) return nullptr;
  for (const OptionName& n : names) {
    if (n.field.empty() || message.substr(at, n.field.size()) != n.field) continue;
    const std::size_t end = at + n.field.size();
    if (end < message.size() && identifier_char(message[end])) continue;
    return &n;
  }
  return nullptr;
}

}  // namespace

std::string name_options(std::string_view message, std::span<const OptionName> names) {
  std::string out;
  out.reserve(message.size());
  std::size_t i = 0;
  while (i < message.size()) {
    if (const OptionName* n = field_at(message, i, names)) {
      out += n->name;
      i += n->field.size();
    } else {
      out += message[i++];
    }
  }
  return out;
}

}  // namespace magtrack
