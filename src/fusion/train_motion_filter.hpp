#pragma once
// The train's motion as an extended Kalman filter state. A train is a heavy body on a fixed
// path: its along-track motion is driven by a jerk that traction and brakes keep small, and its
// heading by the curvature of the track under it, which transition curves change linearly.
// Fixed-size Eigen types only: predict and update never allocate.
#include <Eigen/Core>
#include <array>
#include <cstdint>

namespace trainmouse::fusion {

// NOLINTNEXTLINE(performance-enum-size): indexes Eigen matrices, whose index type is int
enum StateIndex : int {
  kS = 0,     // along-track position since the start of the run as read, m (see kScaleFlush)
  kV,         // speed as read, m/s, forward positive
  kA,         // acceleration as read, m/s^2
  kHeading,   // planar heading relative to the start of the run, rad
  kYawRate,   // rad/s
  kYawAccel,  // rad/s^2: a transition curve is a ramp of the yaw rate
  // Relative error of the correlator's distance scale, one per track construction (flush,
  // ballasted, slab: the bed's depth below the rails differs): it reads (1 + k) * true. They
  // share the unit's own error (camera, gauge), so their prior is correlated, and a fix on one
  // kind of track teaches the others what they share. kS, kV and kA are the motion as the
  // correlator reads it; the true position is kS less what each scale error added to the
  // distance read on its construction (TrainMotionFilter::readDistance).
  kScaleFlush,
  kScaleBallasted,
  kScaleSlab,
  kKeyframeS,        // s at the capture of the correlator's keyframe (a clone of kS)
  kChainageOffset,   // absolute route chainage - s, once tag fixes gave it
  kShiftBias,        // error common to every shift against the current keyframe (sub-pixel
                     // bias, the keyframe's own pose): it does not average out over its frames
  kKeyframeHeading,  // heading at the capture of the SfM module's keyframe (a clone of
                     // kHeading): its rotations are measured against it
  // What the rail fit adds to the curvature, 1/m: edges found off the heads' true edges by an
  // amount that grows with the distance ahead (a running band, the detector's blur). kYawRate
  // and kHeading are as the rails read them (curvature times speed, integrated); the true
  // heading is kHeading - b kS. The curvature updates leave b alone (to the rails the two are
  // one number); the SfM's rotations, which see the true turn, teach it.
  kCurvatureBias,
  kStateSize
};

using StateVector = Eigen::Matrix<double, kStateSize, 1>;
using StateMatrix = Eigen::Matrix<double, kStateSize, kStateSize>;
inline constexpr int kScaleStates = 3;
// The scale state of construction c (0 flush, 1 ballasted, 2 slab: TrackConstruction).
constexpr int scaleIndex(int construction) {
  return kScaleFlush + construction;
}

template <int M>
using MeasurementMatrix = Eigen::Matrix<double, M, kStateSize>;

struct MotionNoise {
  double jerk_psd = 0.5;        // (m/s^3)^2 / Hz
  double yaw_accel_psd = 4e-7;  // white yaw acceleration into the yaw rate, (rad/s^2)^2 / Hz
  double yaw_jerk_psd = 1e-5;   // white yaw jerk into the yaw acceleration, (rad/s^3)^2 / Hz
};

struct UpdateResult {
  bool accepted = false;
  double d2 = 0.0;  // squared Mahalanobis distance of the innovation
};

class TrainMotionFilter {
 public:
  void reset(std::int64_t t_ns, const StateVector& x, const StateMatrix& P);
  // Moves the state to capture time t_ns (not before the current time).
  void predict(std::int64_t t_ns, const MotionNoise& noise);
  // Applies z - h(x) = innovation with Jacobian H and noise R unless its squared Mahalanobis
  // distance exceeds gate_d2 (then the state is left as it was).
  // consider_scale: the scale error is taken into account but not estimated from this
  // measurement (Schmidt-Kalman): relative shifts cannot tell it, and an extended filter would
  // move it on linearisation noise alone while hardly widening its variance.
  template <int M>
  UpdateResult update(const MeasurementMatrix<M>& H, const Eigen::Matrix<double, M, 1>& innovation,
                      const Eigen::Matrix<double, M, M>& R, double gate_d2,
                      bool consider_scale = false);
  // Widens (s, v, a) by white jerk of PSD `jerk_psd` over `seconds`, at the current time: the
  // uncertainty of a manoeuvre the steady model did not expect.
  void addManoeuvre(double jerk_psd, double seconds);
  // The correlator's new keyframe is the current position: copy kS, with its correlations;
  // the new keyframe's shift bias starts afresh with variance bias_var.
  void cloneKeyframe(double bias_var);
  // The SfM module's new keyframe is the current heading: copy kHeading, with its correlations.
  void cloneHeading();
  // Starts the chainage offset from one fix: c = z - s_true, where s_true = value and its
  // Jacobian J (J(kChainageOffset) = 0), so that s_true + c carries exactly the fix's variance and
  // every correlation of s_true.
  void initialiseChainageOffset(double fix_s_m, double fix_var, double value,
                                const MeasurementMatrix<1>& J);
  // The signed distance read on each construction since the start: what its scale error
  // multiplies. Deterministic bookkeeping beside the state, restored with it.
  void addReadDistance(int construction, double ds_m) {
    read_distance_[static_cast<std::size_t>(construction)] += ds_m;
  }
  const std::array<double, kScaleStates>& readDistance() const { return read_distance_; }
  // kS at the SfM module's keyframe (set by cloneHeading): the distance its rotation spans.
  double headingCloneS() const { return heading_clone_s_; }

  const StateVector& x() const { return x_; }
  const StateMatrix& P() const { return P_; }
  std::int64_t t_ns() const { return t_ns_; }

 private:
  StateVector x_ = StateVector::Zero();
  StateMatrix P_ = StateMatrix::Zero();
  std::int64_t t_ns_ = 0;
  std::array<double, kScaleStates> read_distance_{};
  double heading_clone_s_ = 0.0;
};

}  // namespace trainmouse::fusion
