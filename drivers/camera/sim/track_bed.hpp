#pragma once
// What the rail plane looks like: ballast (a texture tiled without exact repetition), sleepers
// every 0.6 m, two rail heads at the gauge, light zones and low-texture stretches. All of it lies
// in the rail plane, so a view of it is exactly the plane-induced homography of the camera pose.
#include <cstdint>
#include <filesystem>
#include <opencv2/core.hpp>
#include <vector>

#include "camera/sim/scenario.hpp"
#include "core/error.hpp"

namespace trainmouse::sim {

// A square power-of-two grey texture in [0, 1] with its mip pyramid (box filter, wrap-around).
class MipTexture {
 public:
  explicit MipTexture(const cv::Mat& grey01);  // CV_32F, square, power of two side
  int size() const { return size_; }
  int levels() const { return static_cast<int>(levels_.size()); }
  // Bilinear on one level, trilinear between levels; x, y in texels of level 0, wrapping.
  float sample(double x, double y, double level) const;
  float mean() const { return mean_; }

 private:
  float bilinear(int level, double x, double y) const;
  int size_ = 0;
  float mean_ = 0.0f;
  std::vector<cv::Mat> levels_;
};

// Procedural ballast of the project's own: stones of 30-60 mm (jittered-grid Voronoi cells
// with shading and dark gaps) and fine grain, seamless, `size` texels of `m_per_px` metres.
cv::Mat makeProceduralBallast(std::uint64_t seed, int size, double m_per_px);
// A photo (any format OpenCV reads) as grey [0, 1], resized to a square power-of-two side.
Expected<cv::Mat> loadTextureImage(const std::filesystem::path& file);

struct TrackBedParams {
  double gauge_m = 1.435;
  double texture_m_per_px = 0.002;
  bool vary_tiles = true;  // seeded flips, rotations and offsets per tile
  bool sleepers = true;
  bool rails = true;
  double sleeper_spacing_m = 0.6;
  double sleeper_width_m = 0.26;  // along track
  double sleeper_length_m = 2.6;  // across track
  double rail_head_width_m = 0.072;
  std::vector<LightZone> light_zones;
  std::vector<LowTexture> low_texture;
};

// The area of the rail plane that one sample stands for: (ws, wd) metres along and across the
// track, and the texture's mip level for it.
struct Footprint {
  double ws = 0.0;
  double wd = 0.0;
  double level = 0.0;
};

// Reflectance of the rail plane at track coordinates (s along, d left), box-filtered over a
// sample's footprint.
class TrackBed {
 public:
  TrackBed(cv::Mat texture01, std::uint64_t seed, TrackBedParams params);
  Footprint footprint(double ws, double wd) const;
  float reflectance(double s, double d, const Footprint& f) const;
  float light(double s) const;
  const TrackBedParams& params() const { return params_; }
  double texelsPerMetre() const { return 1.0 / params_.texture_m_per_px; }

 private:
  float ballast(double s, double d, double level) const;
  MipTexture texture_;
  std::uint64_t tile_key_;
  TrackBedParams params_;
  double tile_m_;
  double rail_centre_;
};

}  // namespace trainmouse::sim
