// Calibrate an array from a calibration acquisition (paper Eqs. 1-4) and save the calibration file:
//   calibrate INPUT OUTPUT.json     INPUT: an EEPROM image (magtrack-cli download) or a CSV
//   calibrate --simulate OUTPUT.json   the simulated paper array turned through 2000 random attitudes
// Exit code 0 when the calibration is accepted (and saved), 1 when its quality gate rejects it, 2 for
// bad input.
#include <magtrack/magtrack.hpp>

#include <cstdio>
#include <string>

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: calibrate INPUT|--simulate OUTPUT.json\n");
    return 2;
  }
  const std::string input = argv[1];
  try {
    const magtrack::SensorArray array = magtrack::SensorArray::paper_3_plus_5();
    magtrack::CalibrationSet set;
    if (input == "--simulate") {
      const auto board = magtrack::sim::SyntheticArray::with_random_errors(array, /*seed=*/7);
      set = magtrack::sim::attitude_calibration_set(board, 2000, /*seed=*/8);
    } else if (input.ends_with(".csv")) {
      set = magtrack::load_calibration_csv(input);
    } else {
      set = magtrack::load_calibration_image(input);
    }
    const magtrack::Calibration calibration = magtrack::calibrate(set, magtrack::options_for_array(array, set));
    std::puts(calibration.summary.c_str());
    if (!calibration.accepted) return 1;
    magtrack::save_calibration(calibration, argv[2]);
    std::printf("saved %s\n", argv[2]);
    return 0;
  } catch (const magtrack::Error& e) {
    std::fprintf(stderr, "calibrate: %s\n", e.what());
    return 2;
  }
}
