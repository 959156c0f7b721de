// The QEMU image's freestanding scene (sim/models/paper_circle_scene): the dipole field's closed form, the
// magnet's path, libmagtrack's own paper_circle scene on its paper array (when built inside the magtrack
// tree), and simulated IST8308s that ask it for their field at each trigger, read by the real driver.
#include "sim/models/paper_circle_scene.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "drivers/ist8308.hpp"
#include "sim/host/sim_sensor_board.hpp"

#ifdef MAGTRACK_FW_TEST_WITH_LIBRARY
#include "magtrack/geometry.hpp"
#include "magtrack/sim.hpp"
#endif

namespace magtrack::fw {
namespace {

using sim::PaperCircleScene;

TEST(PaperCircleScene, DipoleFieldOnAndAcrossTheMomentAxis) {
  const double m[3] = {0.0, 0.0, 1e-3};  // A m^2
  double b[3];
  const double on_axis[3] = {0.0, 0.0, 20.0};  // mm
  sim::dipole_field_ut(on_axis, m, b);
  EXPECT_NEAR(b[2], 2.0 * 1e-7 * 1e-3 / std::pow(20e-3, 3) * 1e6, 1e-9);  // 2 mu0/4pi m / r^3
  EXPECT_NEAR(b[0], 0.0, 1e-12);
  EXPECT_NEAR(b[1], 0.0, 1e-12);
  const double across[3] = {0.0, 20.0, 0.0};
  sim::dipole_field_ut(across, m, b);
  EXPECT_NEAR(b[2], -1e-7 * 1e-3 / std::pow(20e-3, 3) * 1e6, 1e-9);  // -mu0/4pi m / r^3
  EXPECT_NEAR(b[1], 0.0, 1e-12);
}

TEST(PaperCircleScene, TheMagnetGoesRoundItsCircleOnceInTenSecondsPointingOutwards) {
  double p[3], m[3];
  PaperCircleScene::magnet_at(0.0, p, m);
  EXPECT_NEAR(p[0], 10.0, 1e-12);
  EXPECT_NEAR(p[1], 0.0, 1e-12);
  EXPECT_NEAR(p[2], 26.0, 1e-12);
  EXPECT_NEAR(m[0], 1.625e-3, 1e-15);
  PaperCircleScene::magnet_at(2.5, p, m);
  EXPECT_NEAR(p[0], 0.0, 1e-9);
  EXPECT_NEAR(p[1], 10.0, 1e-9);
  EXPECT_NEAR(m[1], 1.625e-3, 1e-12);
  PaperCircleScene::magnet_at(10.0, p, m);
  EXPECT_NEAR(p[0], 10.0, 1e-9);
}

TEST(PaperCircleScene, ASlotWithoutASensorSeesTheBackground) {
  PaperCircleScene scene;
  double b[3];
  scene.field_ut(8, 1234, b);
  EXPECT_EQ(b[0], 0.0);
  EXPECT_EQ(b[1], 20.0);
  EXPECT_EQ(b[2], -42.0);
}

#ifdef MAGTRACK_FW_TEST_WITH_LIBRARY
// The scene is libmagtrack's Scene::paper_circle() on SensorArray::paper_3_plus_5(), ideal sensors.
TEST(PaperCircleScene, IsTheLibrarysPaperCircleSceneOnThePaperArray) {
  const magtrack::SensorArray array = magtrack::SensorArray::paper_3_plus_5();
  const magtrack::sim::Scene scene = magtrack::sim::Scene::paper_circle();
  ASSERT_EQ(array.size(), PaperCircleScene::kSensors);
  EXPECT_NEAR(magtrack::sim::default_magnet_moment(), PaperCircleScene::kMomentAm2, 1e-15);
  for (std::size_t k = 0; k < array.size(); ++k) {
    ASSERT_EQ(array.sensors[k].id, static_cast<int>(k));
    EXPECT_TRUE(array.sensors[k].orientation.isIdentity(0.0)) << "sensor axes are the array's";
    for (int i = 0; i < 3; ++i) EXPECT_NEAR(array.sensors[k].position[i] * 1e3, PaperCircleScene::kPositionsMm[k][static_cast<std::size_t>(i)], 1e-9);
  }
  PaperCircleScene ours;
  for (const std::uint32_t ms : {0u, 1u, 1250u, 3333u, 7000u, 9999u, 123456u}) {
    const magtrack::sim::SceneState state = scene.at(static_cast<double>(ms) * 1e-3);
    for (std::size_t k = 0; k < array.size(); ++k) {
      const Eigen::Vector3d want = state.field_at(array.sensors[k].position) * 1e6;
      double got[3];
      ours.field_ut(static_cast<unsigned>(k), ms, got);
      for (int i = 0; i < 3; ++i) EXPECT_NEAR(got[i], want[i], 1e-9) << "t " << ms << " ms, sensor " << k << ", axis " << i;
    }
  }
}
#endif

// The simulated sensors ask the scene at the trigger (board time then), not at the read.
TEST(PaperCircleScene, SimulatedSensorsMeasureTheSceneWhenTriggered) {
  sim::SimSensorBoard board;
  board.populate(0xFF);
  PaperCircleScene scene;
  for (unsigned b = 0; b < 8; ++b) board.sensors[b]->set_field_source(&scene, b);
  drivers::Ist8308Config config;
  drivers::Ist8308Array sensors(board.i2c, board.clock, config);
  ASSERT_FALSE(sensors.init(drivers::ist8308::Range::k500uT).any());
  board.clock.set_ms(2500);
  ASSERT_FALSE(sensors.trigger().any());
  board.clock.advance_ms(sensors.conversion_ms());
  hw::MagneticSamples out{};
  ASSERT_FALSE(sensors.read(out).any());
  for (unsigned b = 0; b < 8; ++b) {
    double want[3];
    PaperCircleScene::field_at(2.5, PaperCircleScene::kPositionsMm[b].data(), want);
    EXPECT_EQ(out[b].x, static_cast<std::int16_t>(std::lround(want[0] * 6.6))) << b;
    EXPECT_EQ(out[b].y, static_cast<std::int16_t>(std::lround(want[1] * 6.6))) << b;
    EXPECT_EQ(out[b].z, static_cast<std::int16_t>(std::lround(want[2] * 6.6))) << b;
  }
}

}  // namespace
}  // namespace magtrack::fw
