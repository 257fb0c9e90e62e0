#pragma once
// Corner features over the whole track-camera image, with binary descriptors, in a fixed budget
// spread over a grid of cells and in a deterministic order.
//
// FAST-9 corners (segment test on the 16-pixel circle) and 256-bit BRIEF descriptors (ORB's
// binary test on 5x5 box sums, unsteered: between two frames of a train's camera the image does
// not rotate in plane). Both are written here rather than taken from cv::FAST / cv::ORB: those
// allocate on every call (an AutoBuffer per image in FAST; pyramids, key-point vectors and a
// blur in ORB), and the 60 Hz loop must not allocate in its steady state. The result does not
// depend on the thread count: everything runs on the calling thread.
#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

#include "core/config.hpp"
#include "core/error.hpp"
#include "core/geometry.hpp"

namespace trainmouse::sfm {

using Descriptor = std::array<std::uint64_t, 4>;  // 256 bits

// Bit count without the POPCNT instruction (the build targets baseline x86-64, where
// __builtin_popcountll is a library call): the usual SWAR sum, exact for every input.
inline int popcount64(std::uint64_t x) {
  x = x - ((x >> 1) & 0x5555555555555555ull);
  x = (x & 0x3333333333333333ull) + ((x >> 2) & 0x3333333333333333ull);
  x = (x + (x >> 4)) & 0x0f0f0f0f0f0f0f0full;
  return static_cast<int>((x * 0x0101010101010101ull) >> 56);
}

inline int hammingDistance(const Descriptor& a, const Descriptor& b) {
  return popcount64(a[0] ^ b[0]) + popcount64(a[1] ^ b[1]) + popcount64(a[2] ^ b[2]) +
         popcount64(a[3] ^ b[3]);
}

struct Feature {
  int x = 0, y = 0;  // pixel of the corner
  int score = 0;     // FAST response: summed contrast above the threshold on the ring
};

// Total order of features: strongest first, then by row, then by column. Every sort and tie
// break of the module uses it, so the order never depends on how the features were found.
inline bool strongerThan(const Feature& a, const Feature& b) {
  if (a.score != b.score) return a.score > b.score;
  if (a.y != b.y) return a.y < b.y;
  return a.x < b.x;
}

// One frame's features, structure of arrays; capacity fixed at create().
struct FeatureSet {
  std::vector<Feature> points;
  std::vector<Descriptor> descriptors;
  std::vector<Eigen::Vector2d> normalised;  // undistorted normalised image coordinates
  std::size_t size() const { return points.size(); }
  void reserve(std::size_t n);
  void clear();
};

// The camera model of the image binned by `factor` per axis: the same rays, K in binned pixels
// (pixel centres: x' = (x + 0.5) / factor - 0.5); the distortion is in normalised coordinates
// and stays.
CameraModel binnedCamera(const CameraModel& camera, int factor);
// A pixel of the binned image back in the frame's pixels (the inverse of binnedCamera's).
inline Eigen::Vector2d unbinnedPixel(const Eigen::Vector2d& binned, int factor) {
  return (binned.array() + 0.5) * factor - 0.5;
}

// The 8-bit image of the mean over factor x factor pixels of `image` (CV_8UC1 or CV_16UC1 of
// bit_depth bits; a value above that counts as full scale), rounded to nearest; gray must be
// CV_8UC1 of the binned size. One pass over the frame, and no allocation: the loop calls it on
// every frame. allow_avx2 false: not the AVX2 path even where the processor has it (tests compare
// the two; they give the same image).
void binToGray(const cv::Mat& image, int factor, int bit_depth, cv::Mat& gray,
               bool allow_avx2 = true);

class FeatureExtractor {
 public:
  // camera: the track camera (size, bit depth, K, distortion); params: the sfm section.
  static Expected<FeatureExtractor> create(const CameraModel& camera, const SfmParams& params);

  // image: CV_8UC1 or CV_16UC1 of the camera's size. gray receives the 8-bit image (reused when
  // its size and type fit), out the features in the order of strongerThan().
  void extract(const cv::Mat& image, cv::Mat& gray, FeatureSet& out);

  const CameraModel& camera() const { return camera_; }
  // Pixel -> undistorted normalised coordinates (with the camera's distortion).
  Eigen::Vector2d normalise(double x, double y) const;
  // The corner test on 32 lattice points at a time where the processor has AVX2 (same corners
  // as the 16-point path); tests turn it off to compare the two.
  bool usesAvx2() const { return has_avx2_; }
  void disableAvx2() { has_avx2_ = false; }

  static constexpr int kBorder = 18;  // descriptor patch (15) + box (2) + 1
  static_assert(4 * kBorder == kMinSfmImagePx);

 private:
  FeatureExtractor() = default;
  void detect(const cv::Mat& gray);
  void describe(const Feature& f, Descriptor& d) const;

  CameraModel camera_;
  SfmParams params_;
  int cells_ = 0, per_cell_ = 0;
  std::array<int, 16> ring_{};  // offsets of the FAST circle in the 8-bit image
  // The same around an even column in the planes of the even and odd columns: which plane, and
  // the offset in it.
  std::array<int, 16> ring_plane_{}, ring_half_{};
  cv::Mat even_cols_, odd_cols_;
  std::array<std::array<std::int8_t, 4>, 256> pattern_{};  // x1 y1 x2 y2 of each bit
  void boxSums(const cv::Mat& gray);
  // The vector tests on the 16 lattice points from column x0 of row y: their corners into
  // corners_ and score_.
  void latticeBlock(int y, int x0);
  void latticeBlock32(int y, int x0);  // the same with AVX2, where the processor has it
  // The lattice points in `lanes` (bit i: column x0 + 2 i) as corners, each with the score of
  // its kind (bright where bright_lanes has its bit).
  void addLatticeCorners(int y, int x0, std::uint32_t lanes, std::uint32_t bright_lanes,
                         const std::uint16_t* sb, const std::uint16_t* sd);
  bool has_avx2_ = false;  // checked at create(): the build targets baseline x86-64
  // Per bit, the offsets of its two boxes in the box image.
  std::array<std::array<int, 2>, 256> box_offsets_{};
  cv::Mat boxes_;  // CV_16U, the 5x5 sum around each pixel
  std::vector<std::uint16_t> column_sums_;
  cv::Mat score_;  // CV_32S, 0 off corners
  std::vector<Feature> corners_, kept_, cell_sorted_;
  std::vector<int> cell_count_, cell_start_;
};

}  // namespace trainmouse::sfm
