// EKF SLAM with a map of infinite lines (Hessian normal form), as in docs/ekf_line_slam.md.
//
// State x = [x, y, theta, rho_1, alpha_1, ..., rho_n, alpha_n] in the map frame ([m], [m], [rad],
// then [m], [rad] per feature), covariance P (3+2n)^2. Features keep rho >= 0 and alpha in (-pi,
// pi]. Observations are lines in the robot frame with their own 2x2 covariance of (rho, alpha). A
// line enters the state only after min_observations sightings (tentative candidates live outside
// the state). Every public mutator validates its input first and throws std::invalid_argument
// (ValueError in Python) without touching the filter when the input is bad. The n features in the
// state are those near the robot (the active window, window_radius); the others wait outside it
// with their marginal (dormant(), ekf_slam_window.cpp).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <deque>
#include <map>
#include <string>
#include <unordered_map>
#include <vector>

#include "slam_core/geometry.hpp"
#include "slam_core/line_extraction.hpp"

namespace slam_core {

struct ScanLink;  // keyframe_backend.hpp

enum class Association { kNearestNeighbour = 0, kJcbb = 1 };
enum class MeasurementNoise { kLine = 0, kConstant = 1 };

struct EkfConfig {
  // Process noise of one odometry increment u = [u_x, u_y, u_theta], proportional to the motion
  // (zero motion adds zero noise): var(u_x) = var(u_y) = motion_k_d * |d|, var(u_theta) =
  // motion_k_theta * |u_theta| + motion_k_d_theta
  // * |d|, with d = hypot(u_x, u_y).
  double motion_k_d = 0.01;         // [m^2/m] translation variance per metre travelled
  double motion_k_theta = 0.01;     // [rad^2/rad] heading variance per radian turned
  double motion_k_d_theta = 0.001;  // [rad^2/m] heading variance per metre travelled
  double initial_sigma_xy =
      0.001;  // [m] standard deviation of the initial x and y (not 0: finite entropy)
  double initial_sigma_theta = 0.001;  // [rad] standard deviation of the initial heading
  double gate_confidence = 0.95;       // chi^2 gate probability, 2 dof per line: 0.95 -> 5.991
  double new_feature_confidence =
      0.999;  // an unmatched line this close (chi^2 13.8) to a feature is rejected, not
              // added: the 5 % of true matches outside the gate would duplicate walls
  Association association = Association::kNearestNeighbour;
  int jcbb_max_nodes =
      5000;  // JCBB search-tree nodes per scan (bounds the work; best so far is kept)
  int min_observations =
      3;  // sightings before a tentative line becomes a state feature (1: at once)
  int tentative_timeout = 5;  // [scans] tentative lines not seen for this many scans are dropped
  int max_tentative = 200;    // bound on the tentative list
  int prune_miss_limit =
      10;  // prune a feature predicted visible and unmatched this many scans in a row (0: off)
  double prune_range_margin =
      0.2;  // [m] with the scan in the view, a miss needs beams passing this far beyond the
            // feature (a beam ending before it is occlusion, not absence)
  double extent_margin =
      0.5;  // [m] a match needs the observed segment to overlap the feature's extent +- this
  bool line_sides =
      false;  // a line seen from one side never matches (nor merges with) one seen from the other
              // side: walls are opaque, their two faces are two lines (off: any side matches)
  bool merge_enabled =
      true;  // merge two features once they are compatible (the same wall added twice)
  double merge_confidence =
      0.99;  // chi^2 probability (2 dof) of the merge test on the feature difference
  double merge_max_gap =
      0.3;  // [m] ... and their extents must overlap or be at most this far apart
  MeasurementNoise measurement_noise =
      MeasurementNoise::kLine;  // R from each line's fit, or the constant below
  double constant_var_rho =
      4e-4;  // [m^2] constant R variance of rho (only with measurement_noise = constant)
  double constant_var_alpha = 3e-4;  // [rad^2] constant R variance of alpha (ditto)
  double noise_inflation = 1.0;      // R is multiplied by this (model error on real data), >= 1 ...
  double var_floor_rho =
      1e-4;  // [m^2] ... and its rho variance raised to at least this ((1 cm)^2) ...
  double var_floor_alpha =
      3e-5;                 // [rad^2] ... and its alpha variance to at least this (~(0.3 deg)^2)
  int max_features = 1000;  // state size cap (active features): no feature is added beyond it
  // Active window: a feature leaves the state (its marginal kept in a dormant store) once its
  // extent is farther than 1.25 * radius from the robot and it went unmatched for window_keep_scans
  // scans; a dormant feature re-enters (same id) when its extent comes within the radius. radius =
  // max(window_radius, the observe's view max_range; without a view the last radius): a feature the
  // sensor can see is in the state. 0: every feature stays.
  double window_radius = 20.0;            // [m]
  int window_keep_scans = 50;             // [scans]
  double window_reentry_inflation = 2.0;  // a re-entering feature's stored marginal times this
  // Ambiguous re-entry: with the check on, a dormant feature re-enters only while its gate along
  // its normal, sqrt(chi^2 gate) times the standard deviation of the predicted rho (pose and the
  // inflated marginal), is narrower than half the distance to the nearest distinct parallel
  // landmark (active or dormant, normals within 0.1 rad, extents overlapping, offset beyond
  // window_reentry_min_separation): else the wall beside it could win the nearest-neighbour match
  // and the feature stays dormant (the back end's verified closure brings it back).
  bool window_reentry_check = true;
  double window_reentry_min_separation =
      1.0;  // [m] parallel landmarks closer than this are one wall (split or doubled), not distinct
  // The check's gate also widens with the odometry distance travelled since the feature was last
  // matched (entering the window unmatched does not count): this times that distance [m/m] is added
  // (as a standard deviation along the normal) to the predicted rho's. The window drops the
  // pose-landmark cross-covariance, and the filter's P_rr after a long trip through other
  // landmarks' re-entries understates the drift relative to a landmark left long ago (the back
  // end's loop search window grows likewise). Only the check uses it, not the update. 0: the
  // filter's covariance alone.
  double window_reentry_growth = 0.0;
  // Motion check: a test of the odometry against an independent measurement from the laser. The
  // odometry is modelled as a two-component mixture, nominal (Q) or an outlier (wheel slip, a fast
  // spin: Q's standard deviations times motion_outlier_scale). When the scan's lines would pair
  // with motion_check_min_gain more features under the outlier component than under the nominal
  // one (a cheap screen: a wider gate also finds clutter), the scan (the view's ranges) is matched
  // against the previous scan around the odometry increment (correlative scan matching,
  // match_scans, in a window of 3 outlier standard deviations). Only if the match and the
  // increment disagree beyond the chi^2 (3 dof) quantile at motion_check_confidence of their
  // combined covariance is the odometry taken as an outlier: the predict is redone with the
  // product of the match and the outlier component, and the lines are associated again.
  bool motion_check = false;
  double motion_outlier_scale = 5.0;        // outlier component: Q's standard deviations times this
  int motion_check_min_gain = 2;            // [lines] more pairings under it that trigger a match
  double motion_check_confidence = 0.999;   // chi^2 (3 dof) test of odometry vs scan match
  double motion_match_resolution = 0.05;    // [m] likelihood-field cells of the match ...
  double motion_match_sigma = 0.05;         // [m] ... and its endpoint Gaussian
  double motion_match_window_xy = 0.3;      // [m] at most this search window ...
  double motion_match_window_theta = 0.15;  // [rad] ... and this
  double motion_match_max_range = 10.0;     // [m] beams beyond this are not matched
  double motion_match_min_overlap = 0.5;    // fraction of endpoints the match must explain
  bool motion_match_refine = false;         // point-to-line refinement of the match (sub-cell)
  // Heading noise estimated online: a turning scan (|u_theta| >= motion_adapt_min_turn, where the
  // odometry's rotation noise dominates the match's error) is matched against the previous scan;
  // motion_k_theta becomes the median of (d^2 - var_match) / |u_theta| (d: match minus odometry
  // heading) over the median of chi^2(1), over the last motion_adapt_samples (the robot's
  // odometry does not change: a long memory), once motion_adapt_min_samples are in, never below
  // the configured value. The quality of odometry is the robot's, not the sensor's.
  bool motion_adapt = false;
  double motion_adapt_min_turn = 0.2;  // [rad]
  int motion_adapt_samples = 1000;
  int motion_adapt_min_samples = 10;
};

/// A field of view in the robot frame used to predict which features should have been seen (for
/// pruning). With the scan's ranges given, a feature counts as missed only where beams went through
/// it (occlusion-aware); without them, wherever it lies inside the cone.
struct ViewCone {
  double origin_x = 0.0;   // [m] sensor position in the robot frame
  double origin_y = 0.0;   // [m]
  double heading = 0.0;    // [rad] optical axis in the robot frame
  double half_fov = kPi;   // [rad]
  double max_range = 0.0;  // [m]
  std::vector<double>
      ranges;  // [m] beam i from the origin at beam_angle_min + i * beam_angle_increment (robot
               // frame); NaN/inf or <= 0 = no return. Empty: cone only.
  double beam_angle_min = 0.0;        // [rad]
  double beam_angle_increment = 0.0;  // [rad], may be negative (upside-down mount)
};

struct ObserveResult {
  std::vector<int> matched_lines;  // indices into the observed lines
  std::vector<std::int64_t> matched_feature_ids;
  std::vector<double> mahalanobis_sq;  // D^2 of each match
  std::vector<double>
      matched_z;  // 2 per match: the line (rho >= 0, alpha) the update used, robot frame
  std::vector<double>
      matched_R;  // 3 per match: its R (after inflation and floors) as r00, r01, r11
  std::vector<std::int64_t>
      merged_ids;  // 2 per merge: the feature removed, then the one it was merged into
  int num_new_tentative = 0;
  std::vector<std::int64_t>
      promoted_ids;  // tentative lines that entered the state this scan (their new ids)
  std::vector<int>
      rejected_lines;  // near a feature but not matched (gate, exclusion, JCBB), or caps
  int num_merged = 0;
  int num_pruned = 0;
  int num_deactivated = 0;  // features that left the state for the dormant store (active window)
  int num_reactivated = 0;  // dormant features that re-entered it
};

/// The whole filter as plain arrays (save/load, tests). Rows of the per-feature arrays follow the
/// state order.
struct EkfSnapshot {
  Eigen::VectorXd state;
  Eigen::MatrixXd covariance;
  std::vector<std::int64_t> feature_ids;
  Eigen::MatrixXd feature_extents;  // (n, 4): x0, y0, x1, y1 in the map frame [m]
  // (n, 2) or (0, 2): the side each feature faces (observer_side of its last match; a zero row, or
  // no rows: not known)
  Eigen::MatrixXd feature_facings;
  std::vector<int> feature_hits;
  std::vector<int> feature_misses;
  std::vector<std::int64_t> tentative_ids;
  Eigen::MatrixXd
      tentative_lines;  // (t, 5): rho, alpha, var_rho, cov_rho_alpha, var_alpha (map frame)
  Eigen::MatrixXd tentative_extents;  // (t, 4)
  std::vector<int> tentative_counts;
  std::vector<std::int64_t> tentative_last_seen;
  // Dormant features (outside the active window): each its own 2x2 marginal, no cross-covariance,
  // so a saved map costs O(n) in them (not a dense (3+2n)^2 covariance over every feature).
  std::vector<std::int64_t> dormant_ids;
  Eigen::MatrixXd dormant_lines;       // (d, 2): rho, alpha (map frame)
  Eigen::MatrixXd dormant_covariance;  // (d, 4): row-major 2x2 of (rho, alpha)
  Eigen::MatrixXd dormant_extents;     // (d, 4): x0, y0, x1, y1 [m]
  std::vector<int> dormant_hits;
  Eigen::MatrixXd dormant_facings;  // (d, 2) or (0, 2), as feature_facings
  std::int64_t next_id = 0;
  std::int64_t scan_count = 0;
  int num_matched_last = 0;
};

// The models, with their Jacobians (exposed for the finite-difference tests).
/// x_r (+) u and J_f_x, J_f_u.
Pose2 motion_model(const Pose2& x_r, const Eigen::Vector3d& u, Eigen::Matrix3d* J_f_x,
                   Eigen::Matrix3d* J_f_u);
/// Expected robot-frame line of map line m from x_r, flipped to rho >= 0 (J rows flipped with it).
Eigen::Vector2d measurement_model(const Pose2& x_r, const Eigen::Vector2d& m,
                                  Eigen::Matrix<double, 2, 3>* J_h_xr, Eigen::Matrix2d* J_h_mj);
/// Map line of robot-frame line z seen from x_r, flipped to rho >= 0.
Eigen::Vector2d augmentation_model(const Pose2& x_r, const Eigen::Vector2d& z,
                                   Eigen::Matrix<double, 2, 3>* J_g_xr, Eigen::Matrix2d* J_g_z);
/// Process noise Q of increment u (motion-proportional).
Eigen::Matrix3d motion_noise(const EkfConfig& config, const Eigen::Vector3d& u);
/// The line as the filter uses it: z normalised to rho >= 0 and its R (from the fit or constant,
/// inflated, floored). Throws std::invalid_argument (prefixed with `where`) for non-finite input or
/// an R that is not positive definite.
void effective_measurement(const EkfConfig& config, const LineSegment& line,
                           const std::string& where, Eigen::Vector2d* z, Eigen::Matrix2d* R);
/// chi^2 quantile for an even number of degrees of freedom (exact CDF, bisection); dof 2: -2 ln(1 -
/// p).
double chi2_quantile_even(int dof, double p);

class EkfSlam {
 public:
  /// Throws std::invalid_argument naming the first bad config field.
  EkfSlam(const EkfConfig& config, const Pose2& initial_pose);

  void reset(const Pose2& pose);
  void predict(const Eigen::Vector3d& u);
  /// lines in the robot frame; view (robot frame) enables pruning when given. observe_begin +
  /// observe_end.
  ObserveResult observe(const std::vector<LineSegment>& lines, const ViewCone* view);
  /// The first half of observe, all the pose estimate needs: the active window at the prior
  /// pose, gating, association and the mean update x += K v, in O(N m + N m^2) for m matched
  /// rows. Bad lines or view throw std::invalid_argument before any change. Afterwards
  /// state() and pose_covariance() are the posterior; covariance(), snapshot(), predict() and
  /// observe*() throw std::logic_error until observe_end(). A caller publishes the estimate in
  /// between (the node: its latency is the first half alone).
  void observe_begin(const std::vector<LineSegment>& lines, const ViewCone* view);
  /// std::invalid_argument unless observe_begin would take `view` (finite, half_fov > 0, max_range
  /// > 0, and a finite non-zero beam increment when it has ranges): a caller can check before its
  /// predict.
  static void validate_view(const ViewCone& view);
  /// The rest: P -= K S K^T (O(N^2 m)), extents, merging, pruning (the view given to
  /// observe_begin), tentative lines and augmentation. Throws std::logic_error without
  /// observe_begin.
  ObserveResult observe_end();
  bool observe_pending() const { return pending_.active; }

  const EkfConfig& config() const { return config_; }
  const Eigen::VectorXd& state() const { return x_; }
  /// Throws std::logic_error between observe_begin and observe_end (P is not updated yet).
  const Eigen::MatrixXd& covariance() const;
  /// P_rr, the posterior one also between observe_begin and observe_end.
  Eigen::Matrix3d pose_covariance() const;
  /// Features in the state (the active window); num_dormant() more wait outside it.
  int num_features() const { return static_cast<int>(features_.size()); }
  int num_dormant() const { return static_cast<int>(dormant_.size()); }
  int num_tentative() const { return static_cast<int>(tentative_.size()); }
  int num_matched_last() const { return num_matched_last_; }
  /// Motion check (EkfConfig::motion_check) since construction or reset(): scan matches run, and
  /// scans whose odometry increment was taken as an outlier (the predict redone).
  std::int64_t num_motion_checks() const { return num_motion_checks_; }
  std::int64_t num_motion_outliers() const { return num_motion_outliers_; }
  /// Updates redone with a noise floor since construction or reset(): the prior was too wide for
  /// double precision to update with the measurements (absurd odometry); each was weakened.
  std::int64_t num_noise_floor_updates() const { return num_noise_floor_updates_; }
  /// Re-entry check (EkfConfig::window_reentry_check) since construction or reset(): times a
  /// dormant feature in the window's range was held back (once per scan it was held).
  std::int64_t num_reentries_held() const { return num_reentries_held_; }
  /// The heading noise the predict uses [rad^2/rad]: motion_k_theta, or its online estimate
  /// (motion_adapt).
  double motion_k_theta_estimate() const { return motion_k_theta_; }
  /// Q(u) with the current (estimated) heading noise: the predict's, and the back end's odometry
  /// factors'.
  Eigen::Matrix3d motion_noise_now(const Eigen::Vector3d& u) const;
  /// 1/2 ln((2 pi e)^3 det P_rr) [nats]; -inf when P_rr is singular (e.g. at the start with zero
  /// initial sigma).
  double entropy() const;

  /// A state feature's bookkeeping (its rho, alpha live in the state).
  struct Feature {
    std::int64_t id;
    Eigen::Vector2d end0, end1;  // extent endpoints in the map frame [m]
    int hits;
    int misses;
    std::int64_t last_seen;  // scan count of its last match (or entry)
    double seen_path = 0.0;  // [m] path_length_ at its last match (re-entry keeps the dormant's)
    // (1 - 1/window_reentry_inflation) C^-1 of the stored marginal C it re-entered with (zero for a
    // feature that never left): what the inflation took away, given back when it leaves again.
    Eigen::Matrix2d reentry_information = Eigen::Matrix2d::Zero();
    // observer_side of its last match (zero: not known, e.g. restored from a saved state)
    Eigen::Vector2d facing = Eigen::Vector2d::Zero();
  };
  /// A feature outside the active window: its marginal when it left (moved with every correction
  /// since).
  struct Dormant {
    Eigen::Vector2d m;  // (rho, alpha) map frame
    Eigen::Matrix2d C;
    Eigen::Vector2d end0, end1;
    int hits;
    std::vector<std::int64_t> cells;  // its keys in the window's spatial index
    double seen_path = 0.0;           // [m] path_length_ at its last match (import: at the import)
    Eigen::Vector2d facing = Eigen::Vector2d::Zero();  // as Feature::facing
  };
  /// A candidate line outside the state.
  struct Tentative {
    std::int64_t id;
    Eigen::Vector2d m;  // (rho, alpha) map frame
    Eigen::Matrix2d C;  // its covariance
    Eigen::Vector2d end0, end1;
    int count;
    std::int64_t last_seen;
    Eigen::Vector2d facing = Eigen::Vector2d::Zero();  // as Feature::facing
  };
  const std::vector<Feature>& features() const { return features_; }
  const std::vector<Tentative>& tentatives() const { return tentative_; }
  /// By id (ascending).
  const std::map<std::int64_t, Dormant>& dormant() const { return dormant_; }

  /// A back end's correction of a feature: its mean and extent (map frame).
  struct FeatureCorrection {
    std::int64_t id;
    Eigen::Vector2d m;
    Eigen::Vector2d end0, end1;
  };
  /// Continue from a back end's solution: first merges (removed id, kept id): a feature of the
  /// removed id is dropped when the kept one is in the state, else renamed; then the pose and every
  /// feature and tentative line move rigidly by `delta` (map frame: x <- delta (+) x, P rotated
  /// with it; dormant ones too), and the corrected features (active or dormant) take the back end's
  /// means and extents. P is kept otherwise (first-order valid around the new means).
  void apply_correction(const Pose2& delta,
                        const std::vector<std::pair<std::int64_t, std::int64_t>>& merges,
                        const std::vector<FeatureCorrection>& corrections);

  /// The covariance of the pose and of features `features` (state indices, distinct) replaced by
  /// C ((3 + 2k) square: the pose, then each feature's (rho, alpha) in the state's representation),
  /// their cross-covariance with every other feature zero (P stays positive semi-definite: block
  /// diagonal of two). A back end's marginals after an optimization. Throws std::invalid_argument
  /// (nothing changed) for bad indices or a C that is not finite, symmetric and positive definite.
  void replace_covariance(const std::vector<int>& features, const Eigen::MatrixXd& C);

  /// The robot at `pose` with covariance `pose_covariance`, uncorrelated with the map (a pose given
  /// from outside: an initial guess, a relocalization); the map is kept. Throws
  /// std::invalid_argument for a non-finite pose or a covariance that is not symmetric positive
  /// definite.
  void set_pose(const Pose2& pose, const Eigen::Matrix3d& pose_covariance);
  /// Localization on a fixed map (window off: every feature in the state): every feature's
  /// mean, covariance, extent and counts back to those of `map` (the
  /// same feature ids in the same order), the pose-map cross-covariance zero, tentative lines
  /// dropped. The next update is then the pose-only EKF update with the map's uncertainty in the
  /// innovation covariance. Throws std::invalid_argument when the features are not those of `map`
  /// (nothing changed).
  void restore_map(const EkfSnapshot& map);

  /// Localization with a short-term window: the filter's first features are those of `map` (same
  /// ids, same order) and go back to it as in restore_map, uncorrelated with the pose and with the
  /// features after them; the features after them (entered since: short-term landmarks, e.g. moved
  /// furniture) keep their estimate and their correlation with the pose, except those whose ids are
  /// in drop_ids, removed; tentative lines are kept (so that new ones can enter). Throws
  /// std::invalid_argument when the first features are not those of `map` (nothing changed).
  void restore_map_keep_short_term(const EkfSnapshot& map,
                                   const std::vector<std::int64_t>& drop_ids);

  /// The state and covariance of the active features; the dormant ones as 2x2 blocks (dormant_*).
  /// restore() puts the dormant ones back in the dormant store when the window is on, else in the
  /// state after the active ones with zero cross-covariance.
  EkfSnapshot snapshot() const;
  /// Throws std::invalid_argument if the snapshot is inconsistent (sizes, non-finite values,
  /// asymmetric P).
  void restore(const EkfSnapshot& s);

 private:
  // One observation prepared for association: normalised line (rho >= 0), effective R, robot-frame
  // endpoints.
  struct Obs {
    Eigen::Vector2d z;
    Eigen::Matrix2d R;
    Eigen::Vector2d end0, end1;
  };
  // An individually compatible (observation, feature) pair, linearised at the prior.
  struct Candidate {
    int obs;
    int feature;  // index into features_
    double d2;
    Eigen::Vector2d v;  // innovation, angle wrapped
    Eigen::Matrix<double, 2, 3> J_h_xr;
    Eigen::Matrix2d J_h_mj;
  };
  // What gating needs of feature j from the prior, the same for every observed line: h_j(x), its
  // Jacobians and H_j P H_j^T (2x2, without R). Computed once per feature and scan.
  struct Predicted {
    Eigen::Vector2d zh;
    Eigen::Matrix<double, 2, 3> J_h_xr;
    Eigen::Matrix2d J_h_mj;
    Eigen::Matrix2d HPHt;
  };
  // Two rows of H: their non-zero columns and the coefficients there.
  struct SparseBlock {
    std::vector<int> cols;
    Eigen::Matrix<double, 2, Eigen::Dynamic> coeffs;
  };
  struct NewFeature {
    std::int64_t id;
    Eigen::Vector2d z;  // robot frame
    Eigen::Matrix2d R;
    Eigen::Vector2d end0, end1;  // map frame
    int hits;
    Eigen::Vector2d facing = Eigen::Vector2d::Zero();
  };

  int n_state() const { return static_cast<int>(x_.size()); }
  int index_of(std::int64_t id) const;
  Obs prepare(const LineSegment& line, int index) const;
  Predicted predict_measurement(int feature, const Eigen::Matrix3d& P_rr) const;
  Candidate linearize(const Obs& o, int obs_index, int feature, const Predicted& p) const;
  bool overlaps(const Eigen::Vector2d& a_map, const Eigen::Vector2d& b_map,
                const Eigen::Vector2d& m, const Eigen::Vector2d& e0,
                const Eigen::Vector2d& e1) const;
  /// same_side, or true with config line_sides off.
  bool sides_agree(const Eigen::Vector2d& facing, const Eigen::Vector2d& side) const {
    return !config_.line_sides || same_side(facing, side);
  }
  /// Gating of obs against the state features at the prior mean with pose covariance P_rr, and
  /// association; near_feature: per observation, within new_gate_ of a feature.
  std::vector<Candidate> associate(const std::vector<Obs>& obs, const Eigen::Matrix3d& P_rr,
                                   std::vector<char>* near_feature) const;
  /// The motion check (ekf_slam_motion.cpp) for observe_begin, after the nominal association
  /// (pairs, near_feature): true when the predict was redone and both were replaced.
  bool check_motion(const std::vector<Obs>& obs, const ViewCone* view,
                    std::vector<Candidate>* pairs, std::vector<char>* near_feature);
  /// Keeps the view's ranges as the previous scan of the motion check (cleared without ranges).
  void remember_scan(const ViewCone* view);
  /// This scan (view) matched against the previous one around increment u, in a window of at most
  /// these (and the configured) sizes.
  ScanLink match_increment(const ViewCone& view, const Eigen::Vector3d& u, double window_xy,
                           double window_theta);
  /// motion_adapt: a heading sample from a turning scan's match; true when the estimated
  /// motion_k_theta changed (this scan's P_rr redone with it).
  bool adapt_heading_noise(const ViewCone* view);
  std::vector<Candidate> nearest_neighbour(std::vector<Candidate> gated, int num_obs) const;
  std::vector<Candidate> jcbb(const std::vector<Candidate>& gated,
                              const std::vector<Obs>& obs) const;
  /// JCBB's joint test grown by one pairing: with L (rows 0..2k-1) the Cholesky factor of the joint
  /// innovation covariance of pairs[0..k-1] and y = L^-1 v, fills rows 2k, 2k+1 for pairs[k] (the
  /// last) and returns the joint D^2 of all k+1 (d2_prev + |y_k|^2), +inf when the grown S is not
  /// positive definite. O(k^2) instead of the O(k^3) of refactoring S.
  double extend_joint_d2(const std::vector<const Candidate*>& pairs, const std::vector<Obs>& obs,
                         double d2_prev, Eigen::MatrixXd* L, Eigen::VectorXd* y) const;
  // What P's update needs once the mean is updated: W^T = L^-1 (P H^T)^T (m x N, L L^T = S) and the
  // features whose (rho, alpha) the mean update flipped to rho >= 0.
  struct CovarianceUpdate {
    Eigen::MatrixXd Wt;
    std::vector<int> flipped;
  };
  /// x += K v with H given by sparse blocks: O(N m + N m^2). Throws before any change when S is not
  /// positive definite.
  CovarianceUpdate update_mean(const std::vector<SparseBlock>& blocks, const Eigen::VectorXd& v,
                               const Eigen::MatrixXd& R);
  /// P -= K S K^T = W W^T: O(N^2 m).
  void update_covariance(const CovarianceUpdate& u);
  /// Both.
  void sparse_update(const std::vector<SparseBlock>& blocks, const Eigen::VectorXd& v,
                     const Eigen::MatrixXd& R);
  /// Wraps alpha_j; returns true when rho_j < 0 was flipped to (-rho, alpha + pi) in x (P's row and
  /// column still to be negated: flip_covariance).
  bool normalise_feature_mean(int j);
  void flip_covariance(int j);
  void normalise_feature(int j);
  void require_not_pending(const char* what) const;
  /// Extent (e0, e1) grown to cover segment (a, b), all projected on line m.
  void grow_extent(Eigen::Vector2d* e0, Eigen::Vector2d* e1, const Eigen::Vector2d& m,
                   const Eigen::Vector2d& a, const Eigen::Vector2d& b) const;
  void augment(const std::vector<NewFeature>& news);
  void remove_features(std::vector<int> indices);
  /// Throws std::invalid_argument (named `what`) unless the filter's first features are those of
  /// `map` (exact: and no others).
  void check_map_prefix(const EkfSnapshot& map, const char* what, bool exact) const;
  /// The map's features back to `map` (mean, covariance, extents, counts), uncorrelated with the
  /// pose and with the features after them.
  void copy_map_prefix(const EkfSnapshot& map);
  /// Merges features that became compatible with a touched one; appends (removed id, kept id) to
  /// *merged_ids.
  int merge_features(const std::vector<std::int64_t>& touched,
                     std::vector<std::int64_t>* merged_ids);
  bool predicted_visible(const Feature& f, const ViewCone& view) const;

  EkfConfig config_;
  double gate_;        // chi^2 gate for one line
  double new_gate_;    // no new feature from a line with a feature inside this
  double merge_gate_;  // chi^2 gate for the merge test
  Eigen::VectorXd x_;
  Eigen::MatrixXd P_;
  std::vector<Feature> features_;
  std::vector<Tentative> tentative_;
  // Between observe_begin and observe_end.
  struct PendingObserve {
    bool active = false;
    std::vector<Obs> obs;
    std::vector<Candidate> pairs;
    std::vector<char> near_feature;  // per observation: within new_gate_ of some feature
    CovarianceUpdate update;
    Eigen::Matrix3d P_rr = Eigen::Matrix3d::Zero();  // posterior
    int num_deactivated = 0, num_reactivated = 0;
    bool has_view = false;
    ViewCone view;
  };
  PendingObserve pending_;

  // observe_end's steps, in order.
  /// Extents, hits and the result's match arrays of the pairs begun; the matched feature ids.
  std::vector<std::int64_t> record_matches(const PendingObserve& begun, ObserveResult* res);
  /// Counts a miss for each feature predicted visible and unmatched; removes those at
  /// prune_miss_limit.
  int prune_missed(const ViewCone& view, const std::vector<std::int64_t>& matched_ids);
  // An unmatched line far from every feature, in the map frame at the posterior pose.
  struct FreeLine {
    int obs;
    Eigen::Vector2d m, a, b;  // line, segment endpoints
    Eigen::Matrix2d C;
    Eigen::Vector2d side;  // observer_side
  };
  /// The unmatched lines: those near a feature go to res->rejected_lines, the others come back as
  /// free lines.
  std::vector<FreeLine> free_lines(const PendingObserve& begun, ObserveResult* res) const;
  /// Each free line's tentative candidate (index, -1: none): mutual exclusion by increasing D^2.
  std::vector<int> associate_tentative(const std::vector<FreeLine>& lines) const;
  /// Tentative counts and extents, new candidates, promotions (the features to add) and rejections
  /// (caps).
  std::vector<NewFeature> update_tentatives(const PendingObserve& begun,
                                            const std::vector<FreeLine>& lines,
                                            const std::vector<int>& to_tentative,
                                            std::vector<char>* promoted, ObserveResult* res);
  /// Drops promoted candidates and those unseen for tentative_timeout scans.
  void expire_tentatives(const std::vector<char>& promoted);

  // The active window.
  double window_radius(const ViewCone* view) const;
  /// Features out of the window leave the state, dormant ones inside it re-enter (at observe_begin,
  /// before gating).
  void update_window(const ViewCone* view, int* num_deactivated, int* num_reactivated);
  void deactivate(const std::vector<int>& indices);
  void reactivate(const std::vector<std::int64_t>& ids);
  /// window_reentry_check: true when dormant feature d (id) may not re-enter at pose covariance
  /// P_rr, a distinct parallel landmark among `near` (dormant ids) or the active ones being within
  /// twice its gate's half-width along its normal.
  bool reentry_ambiguous(std::int64_t id, const Dormant& d, const Eigen::Matrix3d& P_rr,
                         const std::vector<std::int64_t>& near) const;
  std::vector<std::int64_t> index_cells(const Eigen::Vector2d& a, const Eigen::Vector2d& b) const;
  void index_dormant(std::int64_t id, Dormant* d);
  void unindex_dormant(std::int64_t id, const Dormant& d);
  void rebuild_dormant_index();

  std::map<std::int64_t, Dormant> dormant_;
  // Cell key -> dormant ids.
  std::unordered_map<std::int64_t, std::vector<std::int64_t>> dormant_cells_;
  double cell_size_ = 0.0;  // [m] of dormant_cells_ (the window radius it was built with)
  std::int64_t next_id_ = 0;
  std::int64_t scan_count_ = 0;
  int num_matched_last_ = 0;

  // The motion check's memory (transient: not in the snapshot). The one predict since the last
  // observe, to redo it with another increment: valid only while the pose and P_rr are still
  // those it left.
  struct LastPredict {
    int count = 0;  // predicts since the last observe_begin
    Pose2 x_before = Pose2::Zero(), x_after = Pose2::Zero();
    Eigen::Matrix3d P_rr_before = Eigen::Matrix3d::Zero(), P_rr_after = Eigen::Matrix3d::Zero();
    Eigen::Matrix3d J_f_x = Eigen::Matrix3d::Identity();
    Eigen::Vector3d u = Eigen::Vector3d::Zero();
    Eigen::Matrix3d Q = Eigen::Matrix3d::Zero();
  };
  LastPredict last_predict_;
  // The previous observed scan (robot frame, from its view): ranges [m] (NaN: no return).
  std::vector<float> last_ranges_;
  ScanGeometry last_geometry_;
  SensorMount last_mount_;
  std::int64_t num_motion_checks_ = 0;
  std::int64_t num_motion_outliers_ = 0;
  std::int64_t num_noise_floor_updates_ = 0;
  std::int64_t num_reentries_held_ = 0;
  double path_length_ = 0.0;  // [m] odometry distance predicted since construction or reset()
  // motion_adapt: the last heading samples (variance per radian turned) and the estimate in use.
  std::deque<double> heading_samples_;
  double motion_k_theta_ = 0.0;
};

}  // namespace slam_core
