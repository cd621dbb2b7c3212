// Keyframe bundle adjustment behind the EKF (docs: ../shared/docs/keyframe_backend.md).
//
// Variables: keyframe poses x_k = (x, y, theta) in the map frame and line landmarks m_j = (rho,
// alpha), the EKF's own parametrization (rho >= 0 after every solve). Factors:
//   odometry  r = between(x_{k-1}, x_k) (-) u_k, whitened by Sigma_k (the EKF's motion noise Q(u)
//   composed over
//             the scans since the previous keyframe);
//   line      r = z - h(x_k, m_j) (alpha wrapped), h = the EKF's measurement_model (one
//   implementation, its ρ < 0
//             flip and Jacobians included), whitened by the R the filter used; Huber loss, Cauchy
//             for the observations a loop closure added.
// Gauge: the first keyframe is held constant. Solved with Ceres (sparse normal Cholesky: long walls
// seen from many keyframes make a Schur complement on the poses dense).
//
// Loop closure (independent of the filter's gate): at a keyframe, landmarks last seen >=
// loop_min_travel ago along the path and near the keyframe are candidates; pairs of non-parallel
// observed lines and pairs of candidates give SE(2) hypotheses inside a search window (RANSAC over
// line pairs, scored by chi^2-compatible lines); the best is verified against the raw scans of the
// old keyframes that saw its landmarks (fraction of beam endpoints near old endpoints) and must be
// confirmed by the next keyframe. Accepting merges landmark identities and runs a global BA.
// Options (off by default): the heading window from the odometry's own heading variance since the
// candidates were last seen (loop_search_angle_sigmas), and the best-verified of several distinct
// hypotheses instead of the one with most lines, when unambiguous (loop_verify_hypotheses,
// _margin).
//
// Thread use: make_job() copies what a solve needs (scans are shared immutably), solve() is a free
// function that touches nothing else (run it with the GIL released), apply() writes the result
// back.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <memory>
#include <set>
#include <unordered_map>
#include <vector>

#include "slam_core/ekf_slam.hpp"
#include "slam_core/geometry.hpp"
#include "slam_core/line_extraction.hpp"
#include "slam_core/occupancy_grid.hpp"

namespace slam_core {

struct BackendConfig {
  double keyframe_distance = 0.25;       // [m] a keyframe after this much travel ...
  double keyframe_angle = 0.1745329252;  // [rad] ... or this much rotation ...
  double keyframe_landmark_change =
      0.5;  // ... or when this fraction of the last keyframe's landmarks is not seen
  double odometry_var_floor_xy =
      1e-6;  // [m^2] odometry factor variance floor (zero motion has zero Q)
  double odometry_var_floor_theta = 1e-6;  // [rad^2]
  double huber_delta =
      2.447746830680816;    // whitened line residual where Huber turns linear (sqrt(chi^2_2(0.95)))
  int local_window = 0;     // keyframes re-optimized at each keyframe (0: none)
  int max_iterations = 10;  // Ceres iterations per solve
  int global_every = 0;  // a global BA every this many keyframes (0: only after loops / at the end)
  bool loop_closure = true;          // the back end's own loop detection ...
  double loop_detect_spacing = 1.0;  // [m] ... tried every this much travel (and while confirming)
  double loop_min_travel =
      10.0;  // [m] candidates: landmarks last seen at least this far back on the path
  double loop_search_radius = 1.0;  // [m] hypotheses within this of the keyframe's estimate ...
  double loop_search_growth =
      0.1;  // [m/m] ... plus this per metre travelled since the landmark was seen ...
  double loop_search_radius_max = 8.0;  // [m] ... at most this
  double loop_search_angle = 0.35;  // [rad] heading window (also grows, at growth / 1 m per rad)
  // > 0: the heading window is loop_search_angle + this many standard deviations of the odometry's
  // heading since the candidate landmarks were last seen (the keyframes' odometry covariances
  // summed; an upper bound of the back end's marginal), instead of growing by
  // loop_search_growth rad per metre.
  double loop_search_angle_sigmas = 0.0;
  // [rad] the heading window never beyond this (kPi: unbounded): a hypothesis turned further from
  // the estimate is a place seen from another side (a corridor from its other end), not drift.
  double loop_search_angle_max = kPi;
  // > 1: the this many best distinct hypotheses (by compatible lines) are verified, and the one
  // whose verification score is highest is taken (1: the one with most lines).
  int loop_verify_hypotheses = 1;
  double loop_verify_margin = 0.1;  // ... and only when its score beats every other one's by this
  int loop_min_lines = 3;           // compatible lines a hypothesis needs
  double loop_gate_confidence =
      0.99;  // chi^2 (2 dof) gate of a line against a landmark under a hypothesis
  double loop_pose_sigma_xy = 0.05;     // [m] pose uncertainty added to R when scoring a hypothesis
  double loop_pose_sigma_theta = 0.02;  // [rad]
  bool loop_line_sides = false;         // a line and a landmark seen from opposite sides never pair
  // A line the filter matched to a mapped landmark pairs with it in the loop search (an anchor:
  // hypotheses still need loop_min_lines pairs with old landmarks).
  bool loop_seen_anchors = false;
  double loop_extent_margin =
      0.5;  // [m] the observed segment must overlap the landmark's extent +- this
  double loop_verify_tolerance =
      0.1;  // [m] a beam endpoint counts as explained within this of an old endpoint
  double loop_min_score = 0.8;  // fraction of the keyframe's endpoints (in the old keyframes' area)
                                // explained by the old keyframes' scans
  double loop_min_gain = 0.2;   // ... and by this much more than at the current estimate
  // Verification also counts, unexplained, the endpoints away from the old endpoints that an old
  // scan saw through (its beams at that bearing returned beyond them by 3 tolerances).
  bool loop_verify_free_space = false;
  double loop_confirm_xy = 0.6;  // [m] the next keyframe's hypothesis must agree to within this ...
  double loop_confirm_theta = 0.15;  // [rad] ... and this
  int loop_confirmations = 1;  // further keyframes that must agree before a closure is accepted
  double closure_max_new_outlier_fraction =
      0.01;  // a closure is rolled back when its global solve has more new
             // outlying lines than this fraction of the lines (at least 10) ...
  double closure_max_cost_ratio =
      4.0;  // ... or a cost per observation this many times the solve without it ...
  // ... unless the cost per observation with the closure is at most this fraction of the one
  // without it (0: never): a closure that makes the whole map more consistent is kept even when it
  // exposes more outlying lines (observations the filter had matched to the wrong landmark before
  // the loop closed).
  double closure_keep_cost_ratio = 1.0;
  // A closure check's global solve (with the closure) is searched for landmarks whose outlying
  // observations form one contiguous run of keyframes whose lines, at the solved poses, lie on a
  // parallel line at least closure_split_min_offset from the rest: a wrong re-identification (the
  // filter matched the wall beside it). The run is split off into its own landmark (or relabelled
  // to an existing landmark on that line), the problem solved again and the closure checked again
  // before it is rolled back. A split pair is never merged back by a later closure. At most
  // closure_split_max_landmarks per check (more: a wrong closure, nothing is split).
  bool closure_split = true;
  int closure_split_min_run = 10;         // outlying observations a split run needs (and the rest)
  double closure_split_min_offset = 0.5;  // [m] the run's line this far from the rest's ...
  double closure_split_max_angle = 0.1;   // [rad] ... and parallel to it within this
  int closure_split_max_landmarks = 2;
  // An accepted closure's landmarks first seen after its anchor are placed again from the medoid of
  // their observations at the moved keyframes (false: from their newest observation).
  bool closure_landmark_medoid = true;
  // A kept closure's merge (the filter's landmark of a closure line joined to the old one) is
  // undone when the solve with the closure leaves most of the merged landmark's lines outlying.
  bool closure_undo_outlying_merges = true;
  double rerender_xy = 0.05;  // [m] re-render the grid when a keyframe moved more than this ...
  double rerender_theta = 0.0087;  // [rad] ... or turned more than this
  bool global_on_reobservation =
      false;                   // a global BA when the filter itself re-observes an old landmark ...
  int global_min_gap = 25;     // [keyframes] ... at most once per this many keyframes
  int max_keyframes = 100000;  // keyframe store bound: beyond it keyframes are no longer added
  // A due keyframe is not stored where the store already covers the place and view: a keyframe
  // within this distance [m] and keyframe_angle of the scan's pose that saw all but less than
  // keyframe_landmark_change of the scan's matched landmarks, the scan adding no landmark. The
  // scan's pose is then recorded relative to that keyframe; the odometry since the last stored
  // keyframe goes on composing into the next one's factor. The store then grows with the explored
  // area, not with time. 0: every due keyframe is stored.
  double keyframe_cover_distance = 0.1;
  // Scan links: each keyframe's raw scan matched against the previous keyframe's (correlative scan
  // matching, Olson 2009), a relative-pose factor with the covariance of the match's response (its
  // unconstrained directions, e.g. along a featureless corridor, left free).
  bool scan_link = false;
  double scan_link_sigma = 0.05;       // [m] endpoint likelihood field: Gaussian of this sigma ...
  double scan_link_resolution = 0.02;  // [m] ... on cells of this size
  double scan_link_window_xy = 0.15;   // [m] search window around the filter's relative pose ...
  double scan_link_window_theta = 0.05;  // [rad] ... and heading
  double scan_link_max_range = 10.0;     // [m] beams beyond this are not matched
  double scan_link_min_overlap = 0.5;    // fraction of the scan's endpoints the match must explain
  bool scan_link_refine = false;  // the correlative match refined by point-to-line ICP (sub-cell)
  // Odometry biases in the bundle adjustment: each keyframe's increment is read as
  // ((1 + b_d) u_x, (1 + b_d) u_y, (1 + b_theta) u_theta + b_drift u_x), its bias b a state of the
  // solve (from 0 in each one): a differential drive's mean wheel scale, track width and wheels'
  // scale difference, linearized. Consecutive biases differ by a random walk under a Cauchy loss,
  // so a bias stays constant and jumps where the floor changes (a carpet) instead of ramping; the
  // odometry factors then carry only the white part of the error, and they stay beside scan links.
  bool odometry_bias = false;
  double odometry_bias_walk = 0.001;  // [1/sqrt(m + rad)] sigma of a step per sqrt of the increment
  double odometry_bias_prior = 0.2;   // sigma of the first bias of a chain of keyframes
  double odometry_bias_noise_scale =
      0.01;  // the odometry factors' covariance (the filter's motion noise) times this
};

/// A keyframe's scan matched against the previous keyframe's: its pose in that keyframe's frame.
struct ScanLink {
  bool valid = false;
  Eigen::Vector3d relative = Eigen::Vector3d::Zero();
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Identity();
  double overlap = 0.0;  // fraction of the matched endpoints explained at the best pose
  bool bounded = false;  // every direction bounded by the scans (none left free)
  bool refined = false;  // the point-to-line refinement converged and was taken
};

/// A keyframe's scan, compact: ranges in mm (uint16; kNoReturn where no return or beyond 65.5 m).
struct CompactScan {
  static constexpr std::uint16_t kNoReturn = 65535;
  std::vector<std::uint16_t> ranges_mm;
  ScanGeometry geometry;
  SensorMount mount;
  std::vector<float> ranges() const;  // [m], NaN for kNoReturn
  /// Ranges [m] to the millimetre; one not finite, outside [range_min, range_max] or beyond
  /// 65.5 m is kNoReturn.
  static CompactScan from_ranges(const float* ranges, std::size_t num_ranges,
                                 const ScanGeometry& geometry, const SensorMount& mount);
  std::size_t bytes() const {
    return sizeof(CompactScan) + ranges_mm.size() * sizeof(std::uint16_t);
  }
};

/// One line of a keyframe: the filter's normalised observation (rho >= 0) and R, robot-frame
/// endpoints, and the landmark it belongs to (-1: unmatched).
struct KeyframeLine {
  std::int64_t landmark_id = -1;
  Eigen::Vector2d z = Eigen::Vector2d::Zero();
  Eigen::Matrix2d R = Eigen::Matrix2d::Identity();
  Eigen::Vector2d end0 = Eigen::Vector2d::Zero(), end1 = Eigen::Vector2d::Zero();
  bool loop = false;  // added by a loop closure (Cauchy loss)
};

struct Keyframe {
  double stamp = 0.0;
  Pose2 pose = Pose2::Zero();                          // current estimate [map]
  Pose2 filter_pose = Pose2::Zero();                   // the filter's pose when it was taken
  Eigen::Vector3d odometry = Eigen::Vector3d::Zero();  // u from the previous keyframe (its frame)
  Eigen::Matrix3d odometry_covariance = Eigen::Matrix3d::Zero();
  double path_length = 0.0;  // [m] odometry distance from the first keyframe
  std::vector<KeyframeLine> lines;
  std::shared_ptr<const CompactScan> scan;
  ScanLink link;        // to the previous keyframe (computed by the first solve after it)
  bool linked = false;  // the link was computed (valid or not)
};

struct Landmark {
  Eigen::Vector2d m = Eigen::Vector2d::Zero();  // (rho, alpha) [map]
  Eigen::Vector2d end0 = Eigen::Vector2d::Zero(), end1 = Eigen::Vector2d::Zero();  // extent [map]
  int first_keyframe = -1;  // the oldest and the newest keyframe that observed it
  int last_keyframe = -1;
  Eigen::Vector2d facing = Eigen::Vector2d::Zero();  // observer_side of its newest observation
};

/// What a solve needs, copied (scans shared). The solve's keyframes are a subset (with their
/// indices); loop detection sees every keyframe's pose, path length and scan.
/// The back end's joint marginal covariance of some keyframes' poses and landmarks at a solve's
/// optimum (gauge: the held first keyframes): rows 3i .. 3i + 2 keyframes[i] (x, y, theta), then
/// rows 3K + 2i, 3K + 2i + 1 landmark_ids[i] (rho, alpha) as the solve parameterised it (`means`:
/// rho may be negative). keyframes[0] is the job's newest.
struct MarginalCovariance {
  std::vector<int> keyframes;  // empty: none
  std::vector<Pose2> poses;    // their optimized poses
  std::vector<std::int64_t> landmark_ids;
  std::vector<Eigen::Vector2d> means;
  Eigen::MatrixXd covariance;
};

struct BundleJob {
  BackendConfig config;
  int num_keyframes = 0;            // keyframes 0 .. num_keyframes-1 existed when the job was made
  std::vector<Keyframe> keyframes;  // those in the solve, lines with resolved landmark ids
  std::vector<int> indices;         // their indices
  std::vector<char> constant;       // held constant (gauge, outside the local window)
  std::unordered_map<std::int64_t, Landmark> landmarks;  // every landmark (resolved ids)
  std::vector<Pose2> all_poses;                          // every keyframe: pose, path length, scan
  std::vector<double> all_path_lengths;
  std::vector<std::shared_ptr<const CompactScan>> all_scans;
  // Sum of the keyframes' odometry heading variances up to each keyframe [rad^2] (empty: unknown).
  std::vector<double> all_heading_variance;
  bool detect_loop = false;
  bool global = false;
  std::vector<int> link_needed;   // keyframes whose scan link to the previous one is computed ...
  std::vector<Pose2> link_guess;  // ... from this relative pose (the filter's)
  int pending_confirmations = 0;  // agreeing verified hypotheses of earlier keyframes
  Pose2 pending_correction =
      Pose2::Zero();  // their correction (hypothesis (+) estimate^-1, map frame)
  // After the solve: the marginal covariance of the newest keyframe, these keyframes and these
  // landmarks (resolved ids; those free in the solve).
  bool marginals = false;
  std::vector<int> marginal_keyframes;
  std::vector<std::int64_t> marginal_landmarks;
};

struct LoopClosure {
  bool accepted = false;  // verified and confirmed: merged and optimized
  bool proposed =
      false;  // a hypothesis passed verification (waits for confirmation when not accepted)
  int keyframe = -1;
  Pose2 pose = Pose2::Zero();        // the hypothesized keyframe pose
  Pose2 correction = Pose2::Zero();  // pose (+) estimate^-1 (map frame)
  int num_lines = 0;
  double score = 0.0;  // verification: fraction of endpoints explained at the hypothesis ...
  double score_at_estimate = 0.0;  // ... and at the current estimate
  int confirmations = 0;           // agreeing verified hypotheses including this one
  int anchor_keyframe = -1;        // the newest old keyframe that saw the associated landmarks
  std::vector<std::pair<int, std::int64_t>>
      associations;  // (line index of the keyframe, landmark id)
};

struct BundleResult {
  int num_keyframes = 0;     // the job's num_keyframes
  std::vector<int> indices;  // keyframes solved ...
  std::vector<Pose2> poses;  // ... and their optimized poses
  std::unordered_map<std::int64_t, Eigen::Vector2d>
      landmarks;     // optimized means of the solved landmarks
  LoopClosure loop;  // accepted: nothing solved, apply() merges and asks for a global BA
  std::vector<std::pair<int, ScanLink>> links;  // the job's link_needed, computed
  bool loop_detection_ran = false;
  bool global = false;
  bool converged = false;
  int iterations = 0;
  double initial_cost = 0.0, final_cost = 0.0;
  int num_observations = 0;
  int num_outliers = 0;  // line residuals beyond the Huber radius after the solve ...
  std::vector<std::pair<int, int>> outlier_lines;  // ... as (keyframe index, line index) ...
  std::vector<std::int64_t> outlier_landmarks;     // ... and their landmarks
  MarginalCovariance marginal;   // the job asked for marginals and Ceres computed them
  bool marginal_failed = false;  // ... asked, but the problem was rank deficient
};

/// What apply() changed, for the filter and the grid.
struct BackendCorrection {
  bool applied = false;
  Pose2 last_keyframe_before = Pose2::Zero();  // the newest job keyframe before and after the solve
  Pose2 last_keyframe_after = Pose2::Zero();
  double max_shift_xy = 0.0;     // [m] largest keyframe move
  double max_shift_theta = 0.0;  // [rad]
  bool rerender = false;         // some keyframe moved past rerender_xy / rerender_theta
  std::vector<std::pair<std::int64_t, std::int64_t>> merges;
  MarginalCovariance marginal;  // the solve's, for correct_filter (no keyframes: none)
};

/// The whole keyframe store as flat arrays (saved maps): row k of the kf_* arrays is keyframe k,
/// its lines are rows line_offset(k) .. of the line_* arrays (kf_num_lines), its scan ranges rows
/// .. of scan_ranges_mm (kf_num_ranges); landmarks sorted by id; alias rows (merged id, kept id)
/// sorted. export_state() and import_state() round-trip bit for bit.
struct BackendState {
  using RowMatrixXd = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  using VectorXi64 = Eigen::Matrix<std::int64_t, Eigen::Dynamic, 1>;
  using RowMatrixXi64 =
      Eigen::Matrix<std::int64_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  Eigen::VectorXd kf_stamp;            // (K,)
  RowMatrixXd kf_pose;                 // (K, 3) current estimate
  RowMatrixXd kf_filter_pose;          // (K, 3)
  RowMatrixXd kf_odometry;             // (K, 3)
  RowMatrixXd kf_odometry_covariance;  // (K, 9) row-major 3x3
  Eigen::VectorXd kf_path_length;      // (K,)
  VectorXi64 kf_num_lines;             // (K,)
  VectorXi64 kf_num_ranges;            // (K,), -1: no scan
  RowMatrixXd kf_scan_geometry;        // (K, 4) angle_min, angle_increment, range_min, range_max
  RowMatrixXd kf_scan_mount;           // (K, 4) x, y, theta, upside_down (0/1)
  VectorXi64 line_landmark;            // (L,)
  RowMatrixXd line_z;                  // (L, 2)
  RowMatrixXd line_R;                  // (L, 4) row-major 2x2
  RowMatrixXd line_ends;               // (L, 4) end0, end1 (robot frame)
  VectorXi64 line_loop;                // (L,) 0/1
  Eigen::Matrix<std::uint16_t, Eigen::Dynamic, 1> scan_ranges_mm;  // (sum of kf_num_ranges >= 0,)
  VectorXi64 landmark_id;                                          // (N,)
  RowMatrixXd landmark_m;                                          // (N, 2) rho, alpha
  RowMatrixXd landmark_ends;                                       // (N, 4)
  RowMatrixXi64 landmark_keyframes;                                // (N, 2) first, last
  RowMatrixXi64 alias;                                             // (A, 2)
  Eigen::VectorXd record_stamp;  // (S,) every scan: stamp, keyframe, pose relative to it
  VectorXi64 record_keyframe;    // (S,)
  RowMatrixXd record_relative;   // (S, 3)
  Eigen::VectorXd since = Eigen::VectorXd::Zero(3);  // composed odometry since the last keyframe
  Eigen::VectorXd since_covariance = Eigen::VectorXd::Zero(9);  // row-major 3x3
  // since_distance, last_detection_path, pending_correction x, y, theta
  Eigen::VectorXd scalars = Eigen::VectorXd::Zero(5);
  // started, global_due, last_global, pending_confirmations, session_break, then the six counters
  VectorXi64 flags = VectorXi64::Zero(11);
};

/// Bounds that were hit (never silent).
struct BackendCounters {
  std::int64_t keyframes_dropped = 0;  // max_keyframes reached
  std::int64_t keyframes_culled = 0;   // due but covered (keyframe_cover_distance; this session)
  std::int64_t loops_proposed = 0;
  std::int64_t loops_accepted = 0;
  std::int64_t loops_rejected = 0;     // hypotheses that failed verification or confirmation
  std::int64_t loops_rolled_back = 0;  // accepted, but the global solve with them was inconsistent
  std::int64_t closure_merges_undone =
      0;  // kept closures' merges undone (closure_undo_outlying_merges)
  std::int64_t solves = 0;
  std::int64_t marginal_feedbacks =
      0;                              // corrections that gave the filter the back end's covariance
  std::int64_t marginals_failed = 0;  // ... asked for, not computable (rank deficient, not PD)
};

// Factor models (exposed for the finite-difference tests). r and its Jacobians, unwhitened.
/// r = between(a, b) (-) u with the angle wrapped.
Eigen::Vector3d odometry_residual(const Pose2& a, const Pose2& b, const Eigen::Vector3d& u,
                                  Eigen::Matrix3d* J_r_a, Eigen::Matrix3d* J_r_b);
/// r = z - h(x, m) (alpha wrapped), from the EKF's measurement_model.
Eigen::Vector2d line_residual(const Pose2& x, const Eigen::Vector2d& m, const Eigen::Vector2d& z,
                              Eigen::Matrix<double, 2, 3>* J_r_x, Eigen::Matrix2d* J_r_m);
/// Upper-triangular L with L^T L = C^-1 (C positive definite).
Eigen::MatrixXd whitening(const Eigen::MatrixXd& C);
/// finish_closure's test (exposed for the tests): a closure holds when its global solve has at most
/// closure_max_new_outlier_fraction of the lines (>= 10) more outlying and a cost per observation
/// at most closure_max_cost_ratio times the solve without it, or in any case when its cost per
/// observation is at most closure_keep_cost_ratio times that one.
bool closure_holds(int new_outliers, int num_observations, double cost_per_obs_before,
                   double cost_per_obs_after, const BackendConfig& config);

/// Correlative scan matching of `scan` against `reference` around `guess` (scan's pose in the
/// reference's frame): the mean and covariance of the response distribution over the window.
ScanLink match_scans(const CompactScan& reference, const CompactScan& scan, const Pose2& guess,
                     const BackendConfig& config);

/// Loop verification's score of `scan` at map pose x against old keyframe scans at their poses
/// (the fraction of explained endpoints; 0 with fewer than 20 counted), as detect_loop computes it.
double loop_verify_score(const Pose2& x, const CompactScan& scan,
                         const std::vector<Pose2>& old_poses,
                         const std::vector<std::shared_ptr<const CompactScan>>& old_scans,
                         const BackendConfig& config);

/// The solve (and loop detection when job.detect_loop): touches only the job.
BundleResult solve_bundle(const BundleJob& job);

/// The keyframes' scans integrated at the given poses into a fresh grid.
OccupancyGrid render_keyframes(const GridConfig& config, const std::vector<Pose2>& poses,
                               const std::vector<std::shared_ptr<const CompactScan>>& scans);

class KeyframeBackend {
 public:
  /// Throws std::invalid_argument naming the first bad field.
  KeyframeBackend(const BackendConfig& config, const EkfConfig& ekf_config);

  /// One processed scan: the odometry increment since the previous scan (ignored for the first),
  /// the filter after observe_end (its pose and features), the scan's lines and the filter's result
  /// for them, the raw scan. Returns true when the scan became a keyframe. Also records the scan's
  /// pose relative to its keyframe.
  bool add_scan(double stamp, const Eigen::Vector3d& odometry_increment, const EkfSlam& ekf,
                const std::vector<LineSegment>& lines, const ObserveResult& observed,
                const float* ranges, std::size_t num_ranges, const ScanGeometry& geometry,
                const SensorMount& mount);

  /// A job for the newest keyframe: local BA (global after an EKF-closed loop, every global_every
  /// keyframes, or when global), with loop detection when enabled.
  /// max_iterations > 0: the solve's Ceres iterations instead of config max_iterations (the final
  /// solve of a run converges).
  /// marginals: the solve also computes the joint marginal covariance of the newest keyframe, of
  /// `marginal_keyframes` and of `marginal_landmarks` (the filter's features; ids resolved, unknown
  /// ones left out), which correct_filter then gives the filter.
  BundleJob make_job(bool global, bool detect = true, int max_iterations = 0,
                     bool marginals = false,
                     const std::vector<std::int64_t>& marginal_landmarks = {},
                     const std::vector<int>& marginal_keyframes = {}) const;
  /// global_due() after an accepted loop closure, an EKF-closed loop (an old landmark seen again),
  /// or global_every keyframes. Write a result back (keyframes added since the job move rigidly
  /// with the job's newest keyframe). An accepted loop closure is applied tentatively (merged, the
  /// correction spread): the caller solves the global problem before (`before`, from a job made
  /// before this apply) and after it and calls finish_closure.
  BackendCorrection apply(const BundleResult& result);
  /// Keep the tentative closure when the global solve with it (`after`) is consistent with the one
  /// without it
  /// (`before`): closure_holds (at most closure_max_new_outlier_fraction of the lines more outlying
  /// and a cost per observation at most closure_max_cost_ratio times larger, or a cost per
  /// observation at most closure_keep_cost_ratio times the one without it). Otherwise everything is
  /// rolled back (not applied; counted). Returns the correction for the filter, with the closure's
  /// merges.
  BackendCorrection finish_closure(const BundleResult& before, const BundleResult& after);
  /// closure_split, between the global solve with a tentative closure (`after`) and
  /// finish_closure: when that solve exposes a wrong re-identification (split_landmarks), its run
  /// is split off (undone with the closure if it is rolled back) and true is returned: the caller
  /// solves the global problem again and hands that solve to finish_closure as `after`. False
  /// (nothing changed) otherwise, or with no closure pending.
  bool split_for_closure(const BundleResult& after);
  /// A loop closure given from outside the detector (an operator's manual closure, or a test's
  /// injected one): keyframe `keyframe` is at `pose` [map] and its lines (index into the keyframe's
  /// lines) belong to the given landmarks. Applied tentatively exactly as a detected, verified and
  /// confirmed closure is: the caller runs the same consistency check (a global solve before, this,
  /// a global solve after, finish_closure), which rolls a wrong closure back. Throws
  /// std::invalid_argument naming a bad keyframe, line or landmark, or when a closure is already
  /// pending; the store is then unchanged.
  BackendCorrection propose_closure(int keyframe, const Pose2& pose,
                                    const std::vector<std::pair<int, std::int64_t>>& associations);
  bool closure_pending() const { return static_cast<bool>(snapshot_); }
  /// (new outliers, cost per observation before, after) of the last closure check (after the
  /// splits, when closure_split split a landmark).
  const std::vector<double>& last_closure_check() const { return last_closure_check_; }
  /// The landmarks the last closure check split (closure_split): (landmark, the id its run went
  /// to, observations moved).
  const std::vector<std::array<std::int64_t, 3>>& last_closure_splits() const {
    return last_closure_splits_;
  }
  /// closure_split's search on a solve of the current store (a global one): the splits it would
  /// make, as last_closure_splits(); with `split`, made (the store at the solve's poses, the runs
  /// relabelled, the pairs never merged again; solve again). Not persisted by export_state().
  std::vector<std::array<std::int64_t, 3>> split_landmarks(const BundleResult& solved, bool split);

  /// The filter after a correction: pose = corrected keyframe (+) the filter's motion since it;
  /// landmark means and extents from the back end; merges applied; features and tentative lines the
  /// back end does not know moved rigidly with the pose. With the solve's marginals (make_job
  /// marginals), the covariance of the pose and of those features is the back end's (the pose's:
  /// the keyframe's marginal composed with the odometry covariance since it), uncorrelated with the
  /// filter's other features; otherwise P is the filter's, rotated with the pose.
  void correct_filter(EkfSlam* ekf, const BackendCorrection& c);

  const BackendConfig& config() const { return config_; }
  const std::vector<Keyframe>& keyframes() const { return keyframes_; }
  const std::unordered_map<std::int64_t, Landmark>& landmarks() const { return landmarks_; }
  std::int64_t resolve(std::int64_t id) const;
  const BackendCounters& counters() const { return counters_; }
  bool global_due() const { return global_due_; }
  /// Every scan's pose through its keyframe: (stamp, x, y, theta) rows.
  Eigen::MatrixXd trajectory() const;
  std::size_t scan_bytes() const;
  void reset();

  /// The whole store (throws std::logic_error while a loop closure is being checked).
  BackendState export_state() const;
  /// Replace the whole store; throws std::invalid_argument naming the first inconsistent field, the
  /// store unchanged.
  void import_state(const BackendState& s);
  /// A new session on the same map (continue mode): the next scan becomes a keyframe whose odometry
  /// link to the previous one is loose (the robot was moved between the sessions), and the odometry
  /// since is dropped.
  void start_session();

 private:
  struct ScanRecord {
    double stamp;
    int keyframe;
    Pose2 relative;  // between(keyframe filter pose, scan filter pose)
  };
  bool keyframe_due(const Eigen::Vector3d& since, const ObserveResult& observed) const;
  /// The scan at filter_pose as the store has it now: through the newest keyframe's estimate.
  Pose2 store_pose(const Pose2& filter_pose) const;
  /// The stored keyframe covering a due keyframe at store pose `pose` (keyframe_cover_distance), or
  /// -1.
  int covering_keyframe(const Pose2& pose, const ObserveResult& observed) const;
  void update_extent(std::int64_t id, const Pose2& pose, const KeyframeLine& line);
  /// Every landmark's extent from its observations at the keyframes' poses, as if computed from
  /// scratch in keyframe order; only the landmarks whose mean or observers' poses changed since the
  /// last call (or all, after a relabelling: extents_all_dirty_) are recomputed.
  void recompute_extents();
  /// The medoid of the lines observations (keyframe, line) imply at the stored keyframe poses
  /// (non-empty).
  Eigen::Vector2d medoid_at_store(const std::vector<std::pair<int, int>>& obs) const;
  /// finish_closure of a kept closure: undo its merges whose lines `after` left mostly outlying
  /// (closure_undo_outlying_merges); merged_lines: each merge's lines before the closure.
  void undo_outlying_merges(const BundleResult& after,
                            const std::vector<std::vector<std::pair<int, int>>>& merged_lines);

  BackendConfig config_;
  EkfConfig ekf_config_;
  std::vector<Keyframe> keyframes_;
  std::unordered_map<std::int64_t, Landmark> landmarks_;
  std::unordered_map<std::int64_t, std::int64_t> alias_;  // merged id -> the id it was merged into
  std::vector<ScanRecord> scans_;
  // Since the last keyframe: composed odometry and its covariance, distance travelled.
  Eigen::Vector3d since_ = Eigen::Vector3d::Zero();
  Eigen::Matrix3d since_cov_ = Eigen::Matrix3d::Zero();
  double since_distance_ = 0.0;
  bool started_ = false;
  bool session_break_ =
      false;  // start_session(): the next keyframe is loosely linked to the previous one
  bool global_due_ = false;
  int last_global_ = 0;                  // keyframe count at the last global BA
  double last_detection_path_ = -1e300;  // [m] path length at the last loop detection
  struct Snapshot {
    std::vector<Keyframe> keyframes;
    std::unordered_map<std::int64_t, Landmark> landmarks;
    std::unordered_map<std::int64_t, std::int64_t> alias;
    std::set<std::pair<std::int64_t, std::int64_t>> split_pairs;
  };
  std::unique_ptr<Snapshot> snapshot_;  // the state before a tentative loop closure
  std::vector<std::pair<std::int64_t, std::int64_t>> closure_merges_;
  std::vector<double> last_closure_check_;
  std::vector<std::array<std::int64_t, 3>> last_closure_splits_;
  // Landmark pairs a split separated (resolved ids, smaller first): never merged again.
  std::set<std::pair<std::int64_t, std::int64_t>> split_pairs_;
  int pending_confirmations_ = 0;  // verified hypotheses waiting for confirmation
  Pose2 pending_correction_ = Pose2::Zero();
  BackendCounters counters_;
  // What the extents were last recomputed from (recompute_extents): the keyframes' poses, the
  // landmarks' means; true when lines changed landmark (merges, a closure, a rollback, an import).
  std::vector<Pose2> extent_poses_;
  std::unordered_map<std::int64_t, Eigen::Vector2d> extent_m_;
  bool extents_all_dirty_ = true;
  // Each landmark id's (keyframe, line) observations, of keyframes 0 .. observed_keyframes_ - 1.
  std::unordered_map<std::int64_t, std::vector<std::pair<int, int>>> observations_;
  std::size_t observed_keyframes_ = 0;
  friend struct BackendAccess;
};

}  // namespace slam_core
