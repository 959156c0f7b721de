// Fit one frame with DipoleFit: the paper array reads a magnet 26 mm above it (the synthetic sensor
// model, ideal calibration, 0.15 uT noise), and the 9-parameter fit finds position, moment and background
// with their standard deviations. No allocation and no throw in fit().
#include <magtrack/magtrack.hpp>

#include <cstdio>

int main() {
  const magtrack::SensorArray array = magtrack::SensorArray::paper_3_plus_5();
  magtrack::sim::SyntheticArray board(array);  // ideal sensors
  magtrack::sim::Rng rng(1);
  magtrack::sim::SceneState truth = magtrack::sim::Scene::paper_circle().at(0.25);
  const magtrack::sim::SyntheticFrame reading = board.sample(truth, rng);

  magtrack::DipoleFitOptions options;
  options.noise_sigma = 0.15e-6;  // tesla per axis
  magtrack::DipoleFit fit(array, options);
  magtrack::DipoleState start;  // a rough guess: 20 mm above the middle, moment up
  start.num_dipoles = 1;
  start.dipoles[0].position = Eigen::Vector3d(0.0, 0.0, 20e-3);
  start.dipoles[0].moment = Eigen::Vector3d(0.0, 0.0, magtrack::sim::default_magnet_moment());
  magtrack::DipoleFitResult result;
  if (!fit.fit(reading.ideal, start, &result)) {
    std::puts("the fit did not converge");
    return 1;
  }
  std::puts(result.summary().c_str());
  const double error_mm = (result.dipoles[0].position - truth.dipoles[0].position).norm() * 1e3;
  std::printf("position error %.4f mm, its standard deviation %.4f mm\n", error_mm,
              result.dipoles[0].sigma_position.norm() * 1e3);
  return error_mm < 5.0 * result.dipoles[0].sigma_position.norm() * 1e3 ? 0 : 1;
}
