// Test helper: expects a call to fail with a magtrack::Error whose message names what it should.
#pragma once

#include <gtest/gtest.h>

#include <functional>
#include <string>

#include <magtrack/error.hpp>

namespace magtrack::testing {

// Expects f() to throw magtrack::Error whose message contains `needle`.
inline void expect_error(const std::function<void()>& f, const std::string& needle) {
  try {
    f();
    ADD_FAILURE() << "no error; expected one containing '" << needle << "'";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << "message: " << e.what();
  }
}

}  // namespace magtrack::testing
