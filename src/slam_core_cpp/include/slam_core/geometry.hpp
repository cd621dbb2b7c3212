// SE(2) helpers shared by every part of the core. Angles in [rad], wrapped to (-pi, pi].
#pragma once

#include <Eigen/Core>
#include <cmath>

namespace slam_core {

constexpr double kPi = 3.14159265358979323846;

/// Wrap an angle to (-pi, pi].
inline double wrap_angle(double a) {
  a = std::fmod(a + kPi, 2.0 * kPi);
  if (a <= 0.0) a += 2.0 * kPi;
  return a - kPi;
}

/// A planar pose x = [x, y, theta] ([m], [m], [rad]).
using Pose2 = Eigen::Vector3d;

/// a ⊕ b: b expressed in a's frame, composed onto a.
inline Pose2 compose(const Pose2& a, const Pose2& b) {
  const double c = std::cos(a(2)), s = std::sin(a(2));
  return Pose2(a(0) + c * b(0) - s * b(1), a(1) + s * b(0) + c * b(1), wrap_angle(a(2) + b(2)));
}

/// ⊖a.
inline Pose2 inverse(const Pose2& a) {
  const double c = std::cos(a(2)), s = std::sin(a(2));
  return Pose2(-c * a(0) - s * a(1), s * a(0) - c * a(1), wrap_angle(-a(2)));
}

/// Point p given in frame x, expressed in x's parent frame: R(x_theta) p + x_xy.
inline Eigen::Vector2d transform_point(const Pose2& x, const Eigen::Vector2d& p) {
  const double c = std::cos(x(2)), s = std::sin(x(2));
  return Eigen::Vector2d(x(0) + c * p(0) - s * p(1), x(1) + s * p(0) + c * p(1));
}

/// Coordinate of point p along line m = (rho, alpha), i.e. p . t with t = (-sin alpha, cos alpha).
inline double along_line(const Eigen::Vector2d& m, const Eigen::Vector2d& p) {
  return -std::sin(m(1)) * p(0) + std::cos(m(1)) * p(1);
}

/// ⊖a ⊕ b: the motion from a to b expressed in a's frame.
inline Pose2 between(const Pose2& a, const Pose2& b) { return compose(inverse(a), b); }

/// Line m = (rho, alpha) with the opposite normal: (-rho, alpha + pi) is the same line.
inline Eigen::Vector2d opposite_normal(const Eigen::Vector2d& m) {
  return Eigen::Vector2d(-m(0), wrap_angle(m(1) + kPi));
}

/// Line m in the form with rho >= 0: its opposite normal when rho < 0. True when it flipped: then
/// d rho' / d rho = -1, and the caller negates rho's row of a Jacobian (rho's row and column of a
/// covariance).
inline bool make_rho_non_negative(Eigen::Vector2d* m) {
  if (!((*m)(0) < 0.0)) return false;
  *m = opposite_normal(*m);
  return true;
}

/// a - b for two lines (rho, alpha), taken against b's opposite-normal form when the normals differ
/// by more than pi/2 (lines through or near the origin): (a_rho + b_rho, wrap(a_alpha - b_alpha -
/// pi)). *flipped (optional) says which form: then d/d b_rho = +1, and the caller negates b's rho
/// row of a Jacobian (its rho row and column of a covariance).
inline Eigen::Vector2d line_difference(const Eigen::Vector2d& a, const Eigen::Vector2d& b,
                                       bool* flipped = nullptr) {
  Eigen::Vector2d d(a(0) - b(0), wrap_angle(a(1) - b(1)));
  const bool flip = std::abs(d(1)) > 0.5 * kPi;
  if (flip) d << a(0) + b(0), wrap_angle(a(1) - b(1) - kPi);
  if (flipped != nullptr) *flipped = flip;
  return d;
}

/// The side a line z = (rho >= 0, alpha) observed from pose x faces: the unit normal in the map
/// frame pointing from the line towards the observer (minus z's normal, rotated by x's heading).
/// A wall has two faces, each seen from its own side only: a line seen from the other side is
/// another face (or another wall).
inline Eigen::Vector2d observer_side(const Pose2& x, const Eigen::Vector2d& z) {
  return -Eigen::Vector2d(std::cos(z(1) + x(2)), std::sin(z(1) + x(2)));
}

/// Whether a line observed with `side` (observer_side) can be the line whose observers stood on
/// `facing`'s side (zero: not known, anything can).
inline bool same_side(const Eigen::Vector2d& facing, const Eigen::Vector2d& side) {
  return !(facing.dot(side) < 0.0);
}

}  // namespace slam_core
