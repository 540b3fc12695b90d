// Disparity clean-up at walls (stages/dsm/discontinuity.h) and the step-aware hole fill, on
// hand-made rows with known answers.
#include "stages/dsm/discontinuity.h"

#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "stages/dsm/dsm.h"

namespace sat2dsm::stages::dsm {
namespace {

constexpr float kNan = NAN;

// One row from a list of values (NaN = invalid).
core::Raster<float> Row(const std::vector<float>& v) {
  core::Raster<float> r(static_cast<int64_t>(v.size()), 1);
  for (size_t i = 0; i < v.size(); ++i) r(static_cast<int64_t>(i), 0) = v[i];
  return r;
}

std::vector<int> Invalid(const core::Raster<float>& r) {
  std::vector<int> out;
  for (int64_t x = 0; x < r.width(); ++x)
    if (std::isnan(r(x, 0))) out.push_back(static_cast<int>(x));
  return out;
}

// Ground (d = 0) on the left, an occluded gap, the roof (d = 10) on the right.
core::Raster<float> GroundGapRoof(int gap) {
  std::vector<float> v(30, 10.0f);
  for (int x = 0; x < 10; ++x) v[x] = 0.0f;
  for (int x = 10; x < 10 + gap; ++x) v[x] = kNan;
  return Row(v);
}

TEST(FatteningBand, RemovesTheHighSideNextToTheOccludedGap) {
  FatteningOptions o;
  o.band = 3;
  o.step_px = 2;
  o.max_gap = 8;
  core::Raster<float> r = GroundGapRoof(4);  // roof from x = 14
  RemoveFatteningBand(r, o);
  EXPECT_EQ(Invalid(r), (std::vector<int>{10, 11, 12, 13, 14, 15, 16}));
  // A direct step (no gap) is cleaned the same way.
  r = GroundGapRoof(0);
  RemoveFatteningBand(r, o);
  EXPECT_EQ(Invalid(r), (std::vector<int>{10, 11, 12}));
}

TEST(FatteningBand, LeavesOtherStepsAlone) {
  FatteningOptions o;
  o.band = 3;
  o.step_px = 2;
  o.max_gap = 3;
  core::Raster<float> r = GroundGapRoof(4);  // gap longer than max_gap
  RemoveFatteningBand(r, o);
  EXPECT_EQ(Invalid(r), (std::vector<int>{10, 11, 12, 13}));
  o.max_gap = 8;
  o.step_px = 10;  // the step (10 px) is not larger than the threshold
  RemoveFatteningBand(r, o);
  EXPECT_EQ(Invalid(r), (std::vector<int>{10, 11, 12, 13}));
  // Larger disparities are LOWER surfaces: the d = 0 side is the roof, on the left of the gap,
  // which is then the side facing the right view's occlusions.
  o.step_px = 2;
  o.higher_is_larger = false;
  core::Raster<float> mirrored = r;
  RemoveFatteningBand(mirrored, o);
  EXPECT_EQ(Invalid(mirrored), (std::vector<int>{7, 8, 9, 10, 11, 12, 13}));
  // Larger disparities higher, roof (d = 10) on the LEFT of the gap: not the occluded side ...
  core::Raster<float> left_roof =
      Row({10, 10, 10, 10, 10, 10, 10, 10, 10, 10, kNan, kNan, kNan, kNan, 0, 0, 0, 0, 0, 0});
  o.higher_is_larger = true;
  RemoveFatteningBand(left_roof, o);
  EXPECT_EQ(Invalid(left_roof), (std::vector<int>{10, 11, 12, 13}));
  // ... unless both sides are asked for.
  o.occluded_side_only = false;
  RemoveFatteningBand(left_roof, o);
  EXPECT_EQ(Invalid(left_roof), (std::vector<int>{7, 8, 9, 10, 11, 12, 13}));
}

TEST(SteepDisparities, RemovesRampsSteeperThanTheLimit) {
  // A column: flat d = 0 (rows 0-9), a ramp of 0.5 px per row (rows 10-19), flat d = 5 after.
  core::Raster<float> r(1, 30);
  for (int64_t y = 0; y < 30; ++y)
    r(0, y) = y < 10 ? 0.0f : y < 20 ? 0.5f * static_cast<float>(y - 10) : 5.0f;
  core::Raster<float> keep = r;
  RemoveSteepDisparities(keep, 1, 0.6f);  // the ramp (0.5 px/px) stays
  EXPECT_EQ(Invalid(keep).size(), 0u);
  RemoveSteepDisparities(r, 1, 0.4f);
  int removed = 0, removed_flat = 0;
  for (int64_t y = 0; y < 30; ++y) {
    removed += std::isnan(r(0, y));
    removed_flat += std::isnan(r(0, y)) && (y < 9 || y > 20);
  }
  EXPECT_EQ(removed_flat, 0);
  // Rows 11..19 (central difference 0.5 px/px); the ramp's ends, rows 10 and 20 (0.25 px/px),
  // and the flat rows stay.
  EXPECT_EQ(removed, 9);
}

TEST(HoleFill, StepsAreNotBridged) {
  // Roof 10 m (x 0-4), hole (x 5-6), ground 0 m (x 7-11); one row, so only the row direction
  // sees both sides.
  const core::Raster<float> in = Row({10, 10, 10, 10, 10, kNan, kNan, 0, 0, 0, 0, 0});
  tiling::Scratch scratch;
  core::Raster<float> ramp(in.window()), step(in.window());
  HoleFillStage(3, in.window()).Process(in, ramp, scratch);
  HoleFillStage(3, in.window(), 2.0).Process(in, step, scratch);
  EXPECT_NEAR(ramp(5, 0), 20.0f / 3, 1e-5);
  EXPECT_NEAR(ramp(6, 0), 10.0f / 3, 1e-5);
  EXPECT_TRUE(std::isnan(step(5, 0)));
  EXPECT_TRUE(std::isnan(step(6, 0)));
  EXPECT_EQ(step(4, 0), 10.0f);
  EXPECT_EQ(step(7, 0), 0.0f);
  // Sides 0.5 m apart are not a step at 2 m: the same linear interpolation as without the rule.
  const core::Raster<float> gentle = Row({10, 10, kNan, kNan, 10.5f, 10.5f});
  core::Raster<float> g(gentle.window());
  HoleFillStage(3, gentle.window(), 2.0).Process(gentle, g, scratch);
  EXPECT_NEAR(g(2, 0), 10.0f + 0.5f / 3, 1e-5);
  EXPECT_NEAR(g(3, 0), 10.0f + 1.0f / 3, 1e-5);
}

TEST(HoleFill, AHoleTakesTheDirectionsThatCrossNoStep) {
  // A hole at the centre of a 3 x 3 block on a roof's edge: its row runs from the roof (16 m,
  // left) to the ground (0 m, right), its column along the roof (16 and 16.4 m). With the step
  // rule only the column interpolates (16.2 m); without it the row's ramp (8 m) is the lowest.
  core::Raster<float> in(core::Window{0, 0, 3, 3});
  std::fill(in.values().begin(), in.values().end(), kNan);
  in(0, 1) = 16;
  in(2, 1) = 0;
  in(1, 0) = 16;
  in(1, 2) = 16.4f;
  tiling::Scratch scratch;
  core::Raster<float> rule(in.window()), ramp(in.window());
  HoleFillStage(1, in.window(), 2.0).Process(in, rule, scratch);
  HoleFillStage(1, in.window()).Process(in, ramp, scratch);
  EXPECT_NEAR(rule(1, 1), 16.2f, 1e-5);
  EXPECT_NEAR(ramp(1, 1), 8.0f, 1e-5);
  // The corners see no pair of opposite sides: they stay empty.
  EXPECT_TRUE(std::isnan(rule(0, 0)));
}

TEST(HoleFill, DecidedOnOneSurfaceFilledFromAnother) {
  // The fusion node's fill: holes, sides and steps from `decide`, heights from `values`. Row:
  // sides 10 / 10.5 m in `decide` (no step at 1 m) carrying 20 / 23 m in `values`: the hole
  // interpolates the values (21, 22 m). Second row: `decide` steps 10 -> 12 m where `values` is
  // flat (20 m): no fill, the step is `decide`'s.
  const core::Raster<float> decide = Row({10, 10, kNan, kNan, 10.5f, 10.5f});
  const core::Raster<float> values = Row({20, 20, 7, 7, 23, 23});  // 7: ignored (a hole)
  core::Raster<float> out(decide.window());
  FillHoles(values, decide, 3, 1.0, out);
  EXPECT_EQ(out(1, 0), 20.0f);
  EXPECT_NEAR(out(2, 0), 21.0f, 1e-5);
  EXPECT_NEAR(out(3, 0), 22.0f, 1e-5);
  EXPECT_EQ(out(4, 0), 23.0f);
  const core::Raster<float> stepped = Row({10, 10, kNan, kNan, 12, 12});
  const core::Raster<float> flat = Row({20, 20, 20, 20, 20, 20});
  FillHoles(flat, stepped, 3, 1.0, out);
  EXPECT_TRUE(std::isnan(out(2, 0)));
  EXPECT_TRUE(std::isnan(out(3, 0)));
  EXPECT_EQ(out(0, 0), 20.0f);
}

TEST(Ramps, RemovesValuesBetweenTheTwoSurfaces) {
  // Ground d = 0, a 3-px smear 3, 5, 7, roof d = 10.
  core::Raster<float> r = Row({0, 0, 0, 0, 0, 0, 3, 5, 7, 10, 10, 10, 10, 10, 10});
  RemoveRamps(r, 3, 4.0f, 1.0f);
  EXPECT_EQ(Invalid(r), (std::vector<int>{6, 7, 8}));
  // A gentle slope (no step above 4 px within +-3 px) stays.
  core::Raster<float> slope = Row({0, 0.5f, 1, 1.5f, 2, 2.5f, 3, 3.5f, 4});
  RemoveRamps(slope, 3, 4.0f, 1.0f);
  EXPECT_EQ(Invalid(slope).size(), 0u);
}

TEST(Unconfident, RemovedEverywhereOrOnlyNearSteps) {
  // Ground d = 0 (x 0..9), roof d = 10 (x 10..19); confidence 0.1 at x = 2, 8, 11 and 17.
  std::vector<float> d(20, 10.0f), c(20, 0.9f);
  for (int x = 0; x < 10; ++x) d[x] = 0.0f;
  for (int x : {2, 8, 11, 17}) c[x] = 0.1f;
  core::Raster<float> all = Row(d), conf = Row(c);
  RemoveUnconfident(all, conf, 0.3f, 0, 4.0f);
  EXPECT_EQ(Invalid(all), (std::vector<int>{2, 8, 11, 17}));
  // Radius 3: only those within 3 px of the 10-px step (x 8 and 11) go.
  core::Raster<float> near = Row(d);
  RemoveUnconfident(near, conf, 0.3f, 3, 4.0f);
  EXPECT_EQ(Invalid(near), (std::vector<int>{8, 11}));
  // A step below step_px is no step: nothing goes.
  core::Raster<float> small = Row(d);
  RemoveUnconfident(small, conf, 0.3f, 3, 12.0f);
  EXPECT_EQ(Invalid(small).size(), 0u);
}

TEST(GuidedMedianFilter, SnapsASmearedEdgeToTheImageEdge) {
  // Image edge between x = 7 and x = 8 (grey 50 | 200); the disparity edge smeared 2 px into the
  // bright side (x = 8, 9 carry the dark side's d = 0); further right d = 10.
  std::vector<float> grey(16), d(16);
  for (int x = 0; x < 16; ++x) {
    grey[x] = x < 8 ? 50.0f : 200.0f;
    d[x] = x < 10 ? 0.0f : 10.0f;
  }
  core::Raster<float> disp = Row(d);
  const core::Raster<float> guide = Row(grey);
  GuidedMedian(disp, guide, 4, 8.0f);
  for (int x = 0; x < 16; ++x) EXPECT_EQ(disp(x, 0), x < 8 ? 0.0f : 10.0f) << "x = " << x;
  // Invalid pixels stay invalid and do not vote.
  core::Raster<float> holes = Row({0, 0, kNan, 0, 0});
  GuidedMedian(holes, Row({1, 1, 1, 1, 1}), 2, 8.0f);
  EXPECT_EQ(Invalid(holes), (std::vector<int>{2}));
}

}  // namespace
}  // namespace sat2dsm::stages::dsm
