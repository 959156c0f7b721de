// The defaults that the synthetic sensor model, the fit's noise model, the Session's simulation, the
// precision map, the tools and the Python module all start from, in one place so that they cannot
// disagree. SI units (the tools and Python show them in uT and Hz).
#pragma once

namespace magtrack::defaults {

// White noise per axis of one IST8308 reading, T: the paper's Table 1 (0.15 uT rms at its averaging).
inline constexpr double kNoiseSigma = 0.15e-6;
// Frames per second of the paper's board (and of the simulated device).
inline constexpr double kFrameRateHz = 100.0;

}  // namespace magtrack::defaults
