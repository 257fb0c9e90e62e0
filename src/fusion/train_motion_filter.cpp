#include "fusion/train_motion_filter.hpp"

#include <Eigen/Cholesky>

namespace trainmouse::fusion {

namespace {

// The covariance that white jerk of PSD `psd` adds over `dt` to (position, rate, acceleration),
// integrated exactly: along the track (s, v, a) and in yaw (heading, yaw rate, yaw acceleration).
Eigen::Matrix3d whiteJerkNoise(double psd, double dt) {
  const double dt2 = dt * dt, dt3 = dt2 * dt, dt4 = dt3 * dt, dt5 = dt4 * dt;
  Eigen::Matrix3d Q;
  Q << psd * dt5 / 20.0, psd * dt4 / 8.0, psd * dt3 / 6.0,  //
      psd * dt4 / 8.0, psd * dt3 / 3.0, psd * dt2 / 2.0,    //
      psd * dt3 / 6.0, psd * dt2 / 2.0, psd * dt;
  return Q;
}
static_assert(kV == kS + 1 && kA == kS + 2 && kYawRate == kHeading + 1 &&
              kYawAccel == kHeading + 2);

}  // namespace

void TrainMotionFilter::reset(std::int64_t t_ns, const StateVector& x, const StateMatrix& P) {
  t_ns_ = t_ns;
  read_distance_ = {};
  heading_clone_s_ = 0.0;
  x_ = x;
  P_ = P;
}

void TrainMotionFilter::predict(std::int64_t t_ns, const MotionNoise& noise) {
  if (t_ns <= t_ns_) return;
  const double dt = static_cast<double>(t_ns - t_ns_) * 1e-9;
  t_ns_ = t_ns;
  StateMatrix F = StateMatrix::Identity();
  F(kS, kV) = dt;
  F(kS, kA) = 0.5 * dt * dt;
  F(kV, kA) = dt;
  F(kHeading, kYawRate) = dt;
  F(kHeading, kYawAccel) = 0.5 * dt * dt;
  F(kYawRate, kYawAccel) = dt;
  x_ = F * x_;
  // White jerk into (s, v, a), white yaw jerk into (heading, yaw rate, yaw acceleration) and
  // white yaw acceleration into (heading, yaw rate), integrated exactly over dt (so a dropped
  // frame costs the right amount of certainty).
  StateMatrix Q = StateMatrix::Zero();
  Q.block<3, 3>(kS, kS) = whiteJerkNoise(noise.jerk_psd, dt);
  const double qy = noise.yaw_accel_psd;
  Q(kHeading, kHeading) = qy * dt * dt * dt / 3.0;
  Q(kHeading, kYawRate) = Q(kYawRate, kHeading) = qy * dt * dt / 2.0;
  Q(kYawRate, kYawRate) = qy * dt;
  Q.block<3, 3>(kHeading, kHeading) += whiteJerkNoise(noise.yaw_jerk_psd, dt);
  P_ = F * P_ * F.transpose() + Q;
  P_ = 0.5 * (P_ + P_.transpose()).eval();
}

template <int M>
UpdateResult TrainMotionFilter::update(const MeasurementMatrix<M>& H,
                                       const Eigen::Matrix<double, M, 1>& innovation,
                                       const Eigen::Matrix<double, M, M>& R, double gate_d2,
                                       bool consider_scale) {
  using SquareM = Eigen::Matrix<double, M, M>;
  const Eigen::Matrix<double, kStateSize, M> PHt = P_ * H.transpose();
  const SquareM S = H * PHt + R;
  const Eigen::LDLT<SquareM> ldlt(S);
  UpdateResult r;
  if (ldlt.info() != Eigen::Success || !ldlt.isPositive()) return r;
  const SquareM S_inverse = ldlt.solve(SquareM::Identity());
  r.d2 = innovation.dot(S_inverse * innovation);
  if (!(r.d2 <= gate_d2)) return r;
  Eigen::Matrix<double, kStateSize, M> K = PHt * S_inverse;
  if (consider_scale) K.template middleRows<kScaleStates>(kScaleFlush).setZero();
  x_ += K * innovation;
  // Joseph form: stays symmetric and positive whatever the rounding.
  const StateMatrix IKH = StateMatrix::Identity() - K * H;
  P_ = IKH * P_ * IKH.transpose() + K * R * K.transpose();
  P_ = 0.5 * (P_ + P_.transpose()).eval();
  r.accepted = true;
  return r;
}

template UpdateResult TrainMotionFilter::update<1>(const MeasurementMatrix<1>&,
                                                   const Eigen::Matrix<double, 1, 1>&,
                                                   const Eigen::Matrix<double, 1, 1>&, double,
                                                   bool);
template UpdateResult TrainMotionFilter::update<2>(const MeasurementMatrix<2>&,
                                                   const Eigen::Matrix<double, 2, 1>&,
                                                   const Eigen::Matrix<double, 2, 2>&, double,
                                                   bool);

void TrainMotionFilter::addManoeuvre(double jerk_psd, double seconds) {
  P_.block<3, 3>(kS, kS) += whiteJerkNoise(jerk_psd, seconds);
}

void TrainMotionFilter::cloneKeyframe(double bias_var) {
  x_(kKeyframeS) = x_(kS);
  P_.row(kKeyframeS) = P_.row(kS);
  P_.col(kKeyframeS) = P_.col(kS);
  P_(kKeyframeS, kKeyframeS) = P_(kS, kS);
  x_(kShiftBias) = 0.0;
  P_.row(kShiftBias).setZero();
  P_.col(kShiftBias).setZero();
  P_(kShiftBias, kShiftBias) = bias_var;
}

void TrainMotionFilter::cloneHeading() {
  heading_clone_s_ = x_(kS);
  x_(kKeyframeHeading) = x_(kHeading);
  P_.row(kKeyframeHeading) = P_.row(kHeading);
  P_.col(kKeyframeHeading) = P_.col(kHeading);
  P_(kKeyframeHeading, kKeyframeHeading) = P_(kHeading, kHeading);
}

void TrainMotionFilter::initialiseChainageOffset(double fix_s_m, double fix_var, double value,
                                                 const MeasurementMatrix<1>& J) {
  x_(kChainageOffset) = fix_s_m - value;
  const Eigen::Matrix<double, 1, kStateSize> JP = J * P_;
  for (int j = 0; j < kStateSize; ++j) {
    if (j == kChainageOffset) continue;
    P_(kChainageOffset, j) = P_(j, kChainageOffset) = -JP(0, j);
  }
  P_(kChainageOffset, kChainageOffset) = (JP * J.transpose())(0, 0) + fix_var;
}

}  // namespace trainmouse::fusion
