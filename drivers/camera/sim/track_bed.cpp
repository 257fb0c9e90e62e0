#include "camera/sim/track_bed.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "camera/sim/random.hpp"

namespace trainmouse::sim {

MipTexture::MipTexture(const cv::Mat& grey01) : size_(grey01.cols) {
  CV_Assert(grey01.type() == CV_32FC1 && grey01.rows == grey01.cols && (size_ & (size_ - 1)) == 0);
  levels_.push_back(grey01.clone());
  while (levels_.back().cols > 1) {
    const cv::Mat& a = levels_.back();
    cv::Mat b(a.rows / 2, a.cols / 2, CV_32FC1);
    for (int y = 0; y < b.rows; ++y)
      for (int x = 0; x < b.cols; ++x)
        b.at<float>(y, x) =
            0.25f * (a.at<float>(2 * y, 2 * x) + a.at<float>(2 * y, 2 * x + 1) +
                     a.at<float>(2 * y + 1, 2 * x) + a.at<float>(2 * y + 1, 2 * x + 1));
    levels_.push_back(b);
  }
  mean_ = levels_.back().at<float>(0, 0);
}

float MipTexture::bilinear(int level, double x, double y) const {
  const cv::Mat& m = levels_[static_cast<std::size_t>(level)];
  const int n = m.cols;
  const double scale = 1.0 / static_cast<double>(1 << level);
  // Texel centres of level L sit at (i + 0.5) * 2^L in level-0 texels.
  const double fx = x * scale - 0.5, fy = y * scale - 0.5;
  const double x0f = fastFloor(fx), y0f = fastFloor(fy);
  const float ax = static_cast<float>(fx - x0f), ay = static_cast<float>(fy - y0f);
  const int mask = n - 1;
  const int x0 = static_cast<int>(static_cast<std::int64_t>(x0f) & mask);
  const int y0 = static_cast<int>(static_cast<std::int64_t>(y0f) & mask);
  const int x1 = (x0 + 1) & mask, y1 = (y0 + 1) & mask;
  const float* r0 = m.ptr<float>(y0);
  const float* r1 = m.ptr<float>(y1);
  const float top = r0[x0] + ax * (r0[x1] - r0[x0]);
  const float bottom = r1[x0] + ax * (r1[x1] - r1[x0]);
  return top + ay * (bottom - top);
}

float MipTexture::sample(double x, double y, double level) const {
  const double top = static_cast<double>(levels_.size() - 1);
  level = std::clamp(level, 0.0, top);
  const int l0 = static_cast<int>(level);
  const float f = static_cast<float>(level - l0);
  const float a = bilinear(l0, x, y);
  if (f == 0.0f || l0 + 1 > static_cast<int>(top)) return a;
  return a + f * (bilinear(l0 + 1, x, y) - a);
}

cv::Mat makeProceduralBallast(std::uint64_t seed, int size, double m_per_px) {
  // Stones on a jittered grid, one cell per stone of about 45 mm; the texture wraps, so the grid
  // must divide the size.
  const int cells = std::max(4, static_cast<int>(std::lround(size * m_per_px / 0.045)));
  const double cell = static_cast<double>(size) / cells;
  const std::uint64_t key = streamKey(seed, Stream::Stones);
  struct Stone {
    double x, y, grey, gx, gy;
  };
  std::vector<Stone> stones(static_cast<std::size_t>(cells) * cells);
  for (int j = 0; j < cells; ++j) {
    for (int i = 0; i < cells; ++i) {
      const std::uint64_t h =
          hashKey(key, static_cast<std::uint64_t>(i), static_cast<std::uint64_t>(j));
      Stone& st = stones[static_cast<std::size_t>(j) * cells + i];
      st.x = (i + 0.15 + 0.7 * uniform01(mix64(h + 1))) * cell;
      st.y = (j + 0.15 + 0.7 * uniform01(mix64(h + 2))) * cell;
      st.grey = 0.28 + 0.42 * uniform01(mix64(h + 3));
      const double ang = 6.283185307179586 * uniform01(mix64(h + 4));
      const double tilt = 0.35 * uniform01(mix64(h + 5));
      st.gx = tilt * std::cos(ang) / cell;
      st.gy = tilt * std::sin(ang) / cell;
    }
  }
  cv::Mat out(size, size, CV_32FC1);
  const std::uint64_t grain = streamKey(seed, Stream::FineTexture);
  for (int y = 0; y < size; ++y) {
    for (int x = 0; x < size; ++x) {
      const int ci = static_cast<int>((x + 0.5) / cell), cj = static_cast<int>((y + 0.5) / cell);
      double d1 = 1e30, d2 = 1e30;
      const Stone* best = nullptr;
      for (int dj = -2; dj <= 2; ++dj) {
        for (int di = -2; di <= 2; ++di) {
          const int ii = ((ci + di) % cells + cells) % cells;
          const int jj = ((cj + dj) % cells + cells) % cells;
          const Stone& st = stones[static_cast<std::size_t>(jj) * cells + ii];
          // Position of this stone's copy nearest to the cell neighbour (wrap-around).
          const double sx = st.x + (ci + di - ii) * cell, sy = st.y + (cj + dj - jj) * cell;
          const double dx = x + 0.5 - sx, dy = y + 0.5 - sy;
          const double dd = dx * dx + dy * dy;
          if (dd < d1) {
            d2 = d1;
            d1 = dd;
            best = &st;
          } else if (dd < d2) {
            d2 = dd;
          }
        }
      }
      const double sx = x + 0.5 - best->x, sy = y + 0.5 - best->y;
      // Gap between stones: where the two nearest centres are almost equally far.
      const double edge = (std::sqrt(d2) - std::sqrt(d1)) / cell;
      const double gap = std::clamp(edge / 0.12, 0.0, 1.0);
      double v = best->grey *
                 (1.0 + best->gx * std::remainder(sx, cell) + best->gy * std::remainder(sy, cell));
      v = 0.08 + (v - 0.08) * (0.35 + 0.65 * gap);
      v +=
          0.04 *
          (uniform01(hashKey(grain, static_cast<std::uint64_t>(x), static_cast<std::uint64_t>(y))) -
           0.5);
      out.at<float>(y, x) = static_cast<float>(std::clamp(v, 0.0, 1.0));
    }
  }
  return out;
}

Expected<cv::Mat> loadTextureImage(const std::filesystem::path& file) {
  cv::Mat img = cv::imread(file.string(), cv::IMREAD_GRAYSCALE);
  if (img.empty()) return fail(fmt::format("{}: cannot be read as an image", file.string()));
  if (img.cols < 64 || img.rows < 64)
    return fail(fmt::format("{}: texture is {}x{}, need at least 64x64", file.string(), img.cols,
                            img.rows));
  int side = 1;
  while (side * 2 <= std::min(img.cols, img.rows)) side *= 2;
  // Keep the pixel scale: crop a square of the largest power of two that fits.
  cv::Mat square = img(cv::Rect((img.cols - side) / 2, (img.rows - side) / 2, side, side));
  cv::Mat out;
  square.convertTo(out, CV_32FC1, 1.0 / 255.0);
  return out;
}

TrackBed::TrackBed(cv::Mat texture01, std::uint64_t seed, TrackBedParams params)
    : texture_(texture01),
      tile_key_(streamKey(seed, Stream::TileTransform)),
      params_(std::move(params)),
      tile_m_(texture_.size() * params_.texture_m_per_px),
      rail_centre_(0.5 * params_.gauge_m + 0.5 * params_.rail_head_width_m) {}

float TrackBed::ballast(double s, double d, double level) const {
  const double tx = s / params_.texture_m_per_px, ty = d / params_.texture_m_per_px;
  if (!params_.vary_tiles) return texture_.sample(tx, ty, level);
  const double n = texture_.size();
  const double fi = fastFloor(tx / n), fj = fastFloor(ty / n);
  double u = tx - fi * n, v = ty - fj * n;
  const std::uint64_t h =
      mix64(tile_key_ ^
            (static_cast<std::uint64_t>(static_cast<std::int64_t>(fi)) * 0x9e3779b97f4a7c15ULL) ^
            (static_cast<std::uint64_t>(static_cast<std::int64_t>(fj)) * 0xc2b2ae3d27d4eb4fULL));
  // One of the eight symmetries of the square, and an offset: no two tiles alike.
  if (h & 1) u = n - u;
  if (h & 2) v = n - v;
  if (h & 4) std::swap(u, v);
  u += static_cast<double>((h >> 8) & 0xffff) / 65536.0 * n;
  v += static_cast<double>((h >> 24) & 0xffff) / 65536.0 * n;
  return texture_.sample(u, v, level);
}

namespace {
// Fraction of [x - w/2, x + w/2] covered by [a, b].
double coverage(double x, double w, double a, double b) {
  if (w <= 1e-12) return (x >= a && x < b) ? 1.0 : 0.0;
  const double lo = std::max(x - 0.5 * w, a), hi = std::min(x + 0.5 * w, b);
  return std::max(0.0, hi - lo) / w;
}

// Fraction of [x - w/2, x + w/2] covered by bars of width `bar` centred at k * period.
double periodicCoverage(double x, double w, double period, double bar) {
  auto covered = [&](double t) {  // measure of bars in (-inf, t] minus a linear part: integral
    const double k = fastFloor((t + 0.5 * bar) / period);
    const double r = t + 0.5 * bar - k * period;
    return k * bar + std::min(r, bar);
  };
  if (w <= 1e-12) {
    const double r = x + 0.5 * bar - fastFloor((x + 0.5 * bar) / period) * period;
    return r < bar ? 1.0 : 0.0;
  }
  return (covered(x + 0.5 * w) - covered(x - 0.5 * w)) / w;
}

double smoothStep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3.0 - 2.0 * x);
}
}  // namespace

float TrackBed::light(double s) const {
  double light = 1.0;
  for (const auto& z : params_.light_zones) {
    const double in =
        smoothStep((s - z.start_s) / z.edge_m + 0.5) * smoothStep((z.end_s - s) / z.edge_m + 0.5);
    light *= 1.0 + (z.light - 1.0) * in;
  }
  return static_cast<float>(light);
}

Footprint TrackBed::footprint(double ws, double wd) const {
  const double texels = std::max(ws, wd) / params_.texture_m_per_px;
  return {ws, wd, texels > 1.0 ? std::log2(texels) : 0.0};
}

float TrackBed::reflectance(double s, double d, const Footprint& f) const {
  const double ws = f.ws, wd = f.wd;
  double b = ballast(s, d, f.level);
  for (const auto& lt : params_.low_texture) {
    if (s >= lt.start_s && s < lt.end_s) {
      b = texture_.mean() + lt.contrast * (b - texture_.mean());
      break;
    }
  }
  double r = b;
  if (params_.sleepers) {
    const double across =
        coverage(d, wd, -0.5 * params_.sleeper_length_m, 0.5 * params_.sleeper_length_m);
    const double along =
        periodicCoverage(s, ws, params_.sleeper_spacing_m, params_.sleeper_width_m);
    const double c = across * along;
    // Concrete: bright, with a little of the ballast's grain as surface texture.
    r += c * ((0.62 + 0.08 * (b - texture_.mean())) - r);
  }
  if (params_.rails) {
    const double hw = 0.5 * params_.rail_head_width_m;
    const double c = coverage(d, wd, rail_centre_ - hw, rail_centre_ + hw) +
                     coverage(d, wd, -rail_centre_ - hw, -rail_centre_ + hw);
    r += c * ((0.86 + 0.1 * (b - texture_.mean())) - r);
  }
  return static_cast<float>(r);
}

}  // namespace trainmouse::sim
