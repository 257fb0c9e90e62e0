#pragma once
// What the rail plane looks like: ballast (a texture tiled without exact repetition), sleepers
// every 0.6 m, two rail heads at the gauge, light zones and low-texture stretches. All of it lies
// in the rail plane, so a view of it is exactly the plane-induced homography of the camera pose.
#include <bit>
#include <cstdint>
#include <filesystem>
#include <limits>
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

  int log2Size() const { return log2_size_; }
  // Level `level` as 2x2 blocks: block (x, y) holds texels (x, y), (x, y+1), (x+1, y),
  // (x+1, y+1), wrapping, so that a bilinear lookup is one 16-byte load. Blocks are in Morton
  // (Z) order, for locality in any direction: block (x, y) is at 4 (mortonX()[x] | mortonY()[y]).
  const float* levelQuads(int level) const {
    return quads_.data() + quad_offset_[static_cast<std::size_t>(level)];
  }
  const std::uint32_t* mortonX() const { return morton_x_.data(); }
  const std::uint32_t* mortonY() const { return morton_y_.data(); }

 private:
  int size_ = 0;
  int log2_size_ = 0;
  float mean_ = 0.0f;
  std::vector<cv::Mat> levels_;
  std::vector<float> quads_;
  std::vector<std::size_t> quad_offset_;
  std::vector<std::uint32_t> morton_x_, morton_y_;  // bits of x (y) spread to even (odd) bits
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

// log2(x) for x > 1 to about 1e-9 (exact at powers of two), without a libm call: for mip levels.
inline double mipLog2(double x) {
  const auto bits = std::bit_cast<std::uint64_t>(x);
  double e = static_cast<double>(static_cast<int>(bits >> 52) - 1023);
  double m = std::bit_cast<double>((bits & 0x000fffffffffffffULL) | 0x3ff0000000000000ULL);
  if (m > 1.4142135623730951) {
    m *= 0.5;
    e += 1.0;
  }
  // log2(m) = 2 atanh(z) / ln 2, z = (m - 1) / (m + 1), |z| < 0.172.
  const double z = (m - 1.0) / (m + 1.0), z2 = z * z;
  const double series =
      z * (1.0 + z2 * (1.0 / 3.0 + z2 * (1.0 / 5.0 + z2 * (1.0 / 7.0 + z2 * (1.0 / 9.0)))));
  return e + 2.8853900817779268 * series;  // 2 / ln 2
}

// Reflectance of the rail plane at track coordinates (s along, d left), box-filtered over a
// sample's footprint.
class TrackBed {
 public:
  TrackBed(const cv::Mat& texture01, std::uint64_t seed, TrackBedParams params);
  Footprint footprint(double ws, double wd) const {
    const double texels = (ws > wd ? ws : wd) / params_.texture_m_per_px;
    return {ws, wd, texels > 1.0 ? mipLog2(texels) : 0.0};
  }
  float reflectance(double s, double d, const Footprint& f) const;
  float light(double s) const;
  const TrackBedParams& params() const { return params_; }
  double texelsPerMetre() const { return 1.0 / params_.texture_m_per_px; }

  // What shade() keeps from one call to the next (one per thread): the transform of the last
  // texture tile, as consecutive samples almost always fall in the same tile.
  struct ShadeCache {
    double ti = std::numeric_limits<double>::quiet_NaN(), tj = 0.0;
    bool flip_u = false, flip_v = false, swap = false;
    double off_u = 0.0, off_v = 0.0;
  };
  // Radiance, reflectance(s[k], d[k], f) * light(s[k]), of the `count` samples of one pixel
  // (all with footprint f) into out[k]. What is the same for all of them (mip levels, texture
  // tile, sleeper and rail coverage, light, low texture) is found once.
  void shade(const double* s, const double* d, int count, const Footprint& f, float* out,
             ShadeCache& cache) const;
  // The sum over k of what shade() gives, up to rounding (faster when all samples see only
  // ballast under one light).
  double shadeSum(const double* s, const double* d, int count, const Footprint& f,
                  ShadeCache& cache) const;

 private:
  struct Setup;
  struct Zone {
    double start_s, end_s, edge_m, light;
    // The formula gives 1 outside [out_lo, out_hi] and `full` inside [in_lo, in_hi].
    double out_lo, out_hi, in_lo, in_hi, full;
  };
  void setup(const double* s, const double* d, int count, const Footprint& f, Setup& st,
             ShadeCache& cache) const;
  void tile(double ti, double tj, ShadeCache& cache) const;
  float ballast(double s, double d, const Setup& st, ShadeCache& cache) const;
  double surface(double s, double d, const Setup& st, ShadeCache& cache) const;
  double lightAt(double s) const;
  MipTexture texture_;
  std::uint64_t tile_key_;
  TrackBedParams params_;
  double tile_m_;
  double rail_centre_;
  double texels_per_m_;
  std::vector<Zone> zones_;
};

}  // namespace trainmouse::sim
