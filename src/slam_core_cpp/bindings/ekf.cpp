#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "bindings.hpp"
#include "slam_core/ekf_slam.hpp"

namespace py = pybind11;
using namespace slam_core;

namespace slam_core_bindings {

namespace {
/// A flat vector of pairs as an (n, 2) array.
template <typename T>
Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> pairs(
    const std::vector<T>& flat) {
  using Rows = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  return Rows(Eigen::Map<const Rows>(flat.data(), static_cast<Eigen::Index>(flat.size() / 2), 2));
}

bool is_stack_2x2(const DoubleArray& a, Eigen::Index n) {
  if (n == 0 && a.size() == 0) return true;
  return a.ndim() == 3 && a.shape(0) == n && a.shape(1) == 2 && a.shape(2) == 2;
}
}  // namespace

std::vector<LineSegment> unpack_lines(const Eigen::VectorXd& rho, const Eigen::VectorXd& alpha,
                                      const DoubleArray& covariance, const DoubleArray& endpoints) {
  const Eigen::Index n = rho.size();
  if (alpha.size() != n || !is_stack_2x2(covariance, n) || !is_stack_2x2(endpoints, n)) {
    throw std::invalid_argument(
        "observe: lines must be rho (n), alpha (n), covariance (n, 2, 2), endpoints (n, 2, 2)");
  }
  std::vector<LineSegment> lines(static_cast<std::size_t>(n));
  if (n == 0) return lines;
  const auto c = covariance.unchecked<3>();
  const auto e = endpoints.unchecked<3>();
  for (Eigen::Index i = 0; i < n; ++i) {
    const double c01 = c(i, 0, 1);  // the upper triangle is used
    if (!symmetric_pair(c01, c(i, 1, 0))) {
      throw std::invalid_argument("observe: line covariances must be symmetric");
    }
    LineSegment& l = lines[static_cast<std::size_t>(i)];
    l.rho = rho(i);
    l.alpha = alpha(i);
    l.covariance << c(i, 0, 0), c01, c01, c(i, 1, 1);
    l.start << e(i, 0, 0), e(i, 0, 1);
    l.end << e(i, 1, 0), e(i, 1, 1);
  }
  return lines;
}

RowMatrixXd rows_of_blocks(const DoubleArray& a, py::ssize_t r, py::ssize_t c, const char* name) {
  if (a.size() == 0) return RowMatrixXd(0, r * c);
  if (a.ndim() != 3 || a.shape(1) != r || a.shape(2) != c) {
    throw std::invalid_argument(std::string(name) + " must have shape (n, " + std::to_string(r) +
                                ", " + std::to_string(c) + ")");
  }
  RowMatrixXd out(a.shape(0), r * c);
  std::copy(a.data(), a.data() + a.size(), out.data());
  return out;
}

namespace {
// EkfSnapshot::tentative_lines holds (t, 5) rows rho, alpha, var_rho, cov_rho_alpha, var_alpha;
// Python sees tentative_lines (t, 2) and tentative_covariance (t, 2, 2). Each setter sizes the rows
// to its own array (set_snapshot gives both the same t; restore checks them against the ids).
constexpr Eigen::Index kTentativeColumns = 5;

void set_tentative_columns(Eigen::MatrixXd* rows, Eigen::Index first, const Eigen::MatrixXd& cols) {
  if (rows->rows() != cols.rows() || rows->cols() != kTentativeColumns) {
    Eigen::MatrixXd resized = Eigen::MatrixXd::Zero(cols.rows(), kTentativeColumns);
    if (rows->cols() == kTentativeColumns) {
      const Eigen::Index k = std::min(rows->rows(), cols.rows());
      resized.topRows(k) = rows->topRows(k);
    }
    *rows = resized;
  }
  rows->middleCols(first, cols.cols()) = cols;
}

RowMatrixXd tentative_lines(const EkfSnapshot& s) {
  if (s.tentative_lines.cols() != kTentativeColumns) return RowMatrixXd(0, 2);
  return s.tentative_lines.leftCols(2);
}

py::array_t<double> tentative_covariance(const EkfSnapshot& s) {
  const Eigen::MatrixXd& t = s.tentative_lines;
  const std::size_t n = t.cols() == kTentativeColumns ? static_cast<std::size_t>(t.rows()) : 0;
  return stack_2x2(n, [&](std::size_t i) {
    const Eigen::Index r = static_cast<Eigen::Index>(i);
    return (Eigen::Matrix2d() << t(r, 2), t(r, 3), t(r, 3), t(r, 4)).finished();
  });
}

void set_tentative_lines(EkfSnapshot* s, const RowMatrixXd& lines) {
  if (lines.rows() > 0 && lines.cols() != 2) {
    throw std::invalid_argument("tentative_lines must have shape (t, 2)");
  }
  set_tentative_columns(&s->tentative_lines, 0, lines.leftCols(lines.rows() > 0 ? 2 : 0));
}

void set_tentative_covariance(EkfSnapshot* s, const DoubleArray& covariance) {
  const RowMatrixXd c = rows_of_blocks(covariance, 2, 2, "tentative_covariance");
  Eigen::MatrixXd upper(c.rows(), 3);  // c00, c01, c11
  for (Eigen::Index i = 0; i < c.rows(); ++i) {
    if (!symmetric_pair(c(i, 1), c(i, 2))) {
      throw std::invalid_argument("tentative_covariance must be symmetric");
    }
    upper.row(i) << c(i, 0), c(i, 1), c(i, 3);
  }
  set_tentative_columns(&s->tentative_lines, 2, upper);
}
/// The binding of f(filter, lines, view): the lines unpacked with the GIL held, f run without it.
template <typename F>
auto on_lines(F f) {
  return [f](EkfSlam& s, const Eigen::VectorXd& rho, const Eigen::VectorXd& alpha,
             const DoubleArray& covariance, const DoubleArray& endpoints, const ViewCone* view) {
    const std::vector<LineSegment> lines = unpack_lines(rho, alpha, covariance, endpoints);
    py::gil_scoped_release release;
    return f(s, lines, view);
  };
}

// One row of the map-line arrays below.
struct LineRow {
  std::int64_t id;
  Eigen::Vector2d m;  // (rho, alpha)
  Eigen::Matrix2d C;
  Eigen::Vector2d end0, end1;
};

/// (ids, rho, alpha, covariance (n, 2, 2), extents (n, 2, 2)) of n lines; row(j, &line) gives line
/// j (called once per j, in order).
template <class Row>
py::tuple line_arrays(int n, const Row& row) {
  std::vector<LineRow> rows(static_cast<std::size_t>(n));
  Eigen::Matrix<std::int64_t, Eigen::Dynamic, 1> ids(n);
  Eigen::VectorXd rho(n), alpha(n);
  for (int j = 0; j < n; ++j) {
    LineRow& l = rows[static_cast<std::size_t>(j)];
    row(j, &l);
    ids(j) = l.id;
    rho(j) = l.m(0);
    alpha(j) = l.m(1);
  }
  const auto cov = stack_2x2(rows.size(), [&](std::size_t j) { return rows[j].C; });
  const auto ext = stack_2x2(
      rows.size(), [&](std::size_t j) { return segment_rows(rows[j].end0, rows[j].end1); });
  return py::make_tuple(ids, rho, alpha, cov, ext);
}

/// Property `name` of EkfSnapshot over an (n, 2) matrix member: Python reads and writes (n, 2)
/// arrays, an empty one as (0, 2); `shape` names n in the error ("(d, 2)").
void def_pairs(py::class_<EkfSnapshot>& cls, const char* name, Eigen::MatrixXd EkfSnapshot::*member,
               const char* shape, const char* doc) {
  const std::string error = std::string(name) + " must have shape " + shape;
  cls.def_property(
      name,
      [member](const EkfSnapshot& s) -> RowMatrixXd {
        if ((s.*member).cols() != 2) return RowMatrixXd(0, 2);
        return s.*member;
      },
      [member, error](EkfSnapshot& s, const RowMatrixXd& a) {
        if (a.size() > 0 && a.cols() != 2) throw std::invalid_argument(error);
        s.*member = a.size() > 0 ? Eigen::MatrixXd(a) : Eigen::MatrixXd(0, 2);
      },
      doc);
}
}  // namespace

void init_ekf(py::module_& m) {
  // The long calls (predict, observe, P's copies, entropy, snapshots) run with the GIL released:
  // pure C++ on arguments already converted (Eigen, std::vector, C++ objects). The Python wrapper's
  // lock keeps one filter to one thread at a time.
  const auto kReleaseGil = py::call_guard<py::gil_scoped_release>();
  py::enum_<Association>(m, "Association")
      .value("nearest_neighbour", Association::kNearestNeighbour)
      .value("jcbb", Association::kJcbb);
  py::enum_<MeasurementNoise>(m, "MeasurementNoise")
      .value("line", MeasurementNoise::kLine)
      .value("constant", MeasurementNoise::kConstant);

  py::class_<EkfConfig>(m, "EkfConfig")
      .def(py::init<>())
      .def_readwrite("motion_k_d", &EkfConfig::motion_k_d)
      .def_readwrite("motion_k_theta", &EkfConfig::motion_k_theta)
      .def_readwrite("motion_k_d_theta", &EkfConfig::motion_k_d_theta)
      .def_readwrite("initial_sigma_xy", &EkfConfig::initial_sigma_xy)
      .def_readwrite("initial_sigma_theta", &EkfConfig::initial_sigma_theta)
      .def_readwrite("gate_confidence", &EkfConfig::gate_confidence)
      .def_readwrite("new_feature_confidence", &EkfConfig::new_feature_confidence)
      .def_readwrite("association", &EkfConfig::association)
      .def_readwrite("jcbb_max_nodes", &EkfConfig::jcbb_max_nodes)
      .def_readwrite("min_observations", &EkfConfig::min_observations)
      .def_readwrite("tentative_timeout", &EkfConfig::tentative_timeout)
      .def_readwrite("max_tentative", &EkfConfig::max_tentative)
      .def_readwrite("prune_miss_limit", &EkfConfig::prune_miss_limit)
      .def_readwrite("prune_range_margin", &EkfConfig::prune_range_margin)
      .def_readwrite("extent_margin", &EkfConfig::extent_margin)
      .def_readwrite("line_sides", &EkfConfig::line_sides)
      .def_readwrite("merge_enabled", &EkfConfig::merge_enabled)
      .def_readwrite("merge_confidence", &EkfConfig::merge_confidence)
      .def_readwrite("merge_max_gap", &EkfConfig::merge_max_gap)
      .def_readwrite("measurement_noise", &EkfConfig::measurement_noise)
      .def_readwrite("constant_var_rho", &EkfConfig::constant_var_rho)
      .def_readwrite("constant_var_alpha", &EkfConfig::constant_var_alpha)
      .def_readwrite("noise_inflation", &EkfConfig::noise_inflation)
      .def_readwrite("var_floor_rho", &EkfConfig::var_floor_rho)
      .def_readwrite("var_floor_alpha", &EkfConfig::var_floor_alpha)
      .def_readwrite("max_features", &EkfConfig::max_features)
      .def_readwrite("window_radius", &EkfConfig::window_radius)
      .def_readwrite("window_keep_scans", &EkfConfig::window_keep_scans)
      .def_readwrite("window_reentry_inflation", &EkfConfig::window_reentry_inflation)
      .def_readwrite("window_reentry_check", &EkfConfig::window_reentry_check)
      .def_readwrite("window_reentry_min_separation", &EkfConfig::window_reentry_min_separation)
      .def_readwrite("window_reentry_growth", &EkfConfig::window_reentry_growth)
      .def_readwrite("motion_check", &EkfConfig::motion_check)
      .def_readwrite("motion_outlier_scale", &EkfConfig::motion_outlier_scale)
      .def_readwrite("motion_check_min_gain", &EkfConfig::motion_check_min_gain)
      .def_readwrite("motion_check_confidence", &EkfConfig::motion_check_confidence)
      .def_readwrite("motion_match_resolution", &EkfConfig::motion_match_resolution)
      .def_readwrite("motion_match_sigma", &EkfConfig::motion_match_sigma)
      .def_readwrite("motion_match_window_xy", &EkfConfig::motion_match_window_xy)
      .def_readwrite("motion_match_window_theta", &EkfConfig::motion_match_window_theta)
      .def_readwrite("motion_match_max_range", &EkfConfig::motion_match_max_range)
      .def_readwrite("motion_match_min_overlap", &EkfConfig::motion_match_min_overlap)
      .def_readwrite("motion_match_refine", &EkfConfig::motion_match_refine)
      .def_readwrite("motion_adapt", &EkfConfig::motion_adapt)
      .def_readwrite("motion_adapt_min_turn", &EkfConfig::motion_adapt_min_turn)
      .def_readwrite("motion_adapt_samples", &EkfConfig::motion_adapt_samples)
      .def_readwrite("motion_adapt_min_samples", &EkfConfig::motion_adapt_min_samples);

  py::class_<ViewCone>(m, "ViewCone")
      .def(py::init([](double ox, double oy, double heading, double half_fov, double max_range,
                       std::vector<double> ranges, double beam_angle_min,
                       double beam_angle_increment) {
             return ViewCone{ox,
                             oy,
                             heading,
                             half_fov,
                             max_range,
                             std::move(ranges),
                             beam_angle_min,
                             beam_angle_increment};
           }),
           py::arg("origin_x"), py::arg("origin_y"), py::arg("heading"), py::arg("half_fov"),
           py::arg("max_range"), py::arg("ranges") = std::vector<double>(),
           py::arg("beam_angle_min") = 0.0, py::arg("beam_angle_increment") = 0.0);

  py::class_<ObserveResult>(m, "ObserveResult")
      .def_readonly("matched_lines", &ObserveResult::matched_lines)
      .def_readonly("matched_feature_ids", &ObserveResult::matched_feature_ids)
      .def_readonly("mahalanobis_sq", &ObserveResult::mahalanobis_sq)
      .def_property_readonly("matched_z", [](const ObserveResult& r) { return pairs(r.matched_z); })
      .def_property_readonly("matched_covariance",
                             [](const ObserveResult& r) {
                               return stack_2x2(r.matched_R.size() / 3, [&](std::size_t k) {
                                 const double* R = &r.matched_R[3 * k];  // r00, r01, r11
                                 return (Eigen::Matrix2d() << R[0], R[1], R[1], R[2]).finished();
                               });
                             })
      .def_property_readonly("merged_ids",
                             [](const ObserveResult& r) { return pairs(r.merged_ids); })
      .def_readonly("num_new_tentative", &ObserveResult::num_new_tentative)
      .def_readonly("promoted_ids", &ObserveResult::promoted_ids)
      .def_readonly("rejected_lines", &ObserveResult::rejected_lines)
      .def_readonly("num_merged", &ObserveResult::num_merged)
      .def_readonly("num_pruned", &ObserveResult::num_pruned)
      .def_readonly("num_deactivated", &ObserveResult::num_deactivated)
      .def_readonly("num_reactivated", &ObserveResult::num_reactivated);

  py::class_<EkfSnapshot> snapshot(m, "EkfSnapshot");
  def_row_blocks(snapshot, "feature_extents", &EkfSnapshot::feature_extents, 2, 2,
                 "(n, 2, 2): each feature's visible ends [[x0, y0], [x1, y1]] (map frame) [m]");
  def_row_blocks(snapshot, "tentative_extents", &EkfSnapshot::tentative_extents, 2, 2,
                 "(t, 2, 2) endpoints [m]");
  def_row_blocks(snapshot, "dormant_covariance", &EkfSnapshot::dormant_covariance, 2, 2,
                 "(d, 2, 2): each dormant feature's marginal covariance of (rho, alpha)");
  def_row_blocks(snapshot, "dormant_extents", &EkfSnapshot::dormant_extents, 2, 2,
                 "(d, 2, 2) endpoints [m]");
  snapshot.def(py::init<>())
      .def_readwrite("state", &EkfSnapshot::state)
      .def_readwrite("covariance", &EkfSnapshot::covariance)
      .def_readwrite("feature_ids", &EkfSnapshot::feature_ids)
      .def_readwrite("feature_hits", &EkfSnapshot::feature_hits)
      .def_readwrite("feature_misses", &EkfSnapshot::feature_misses)
      .def_readwrite("tentative_ids", &EkfSnapshot::tentative_ids)
      .def_property(
          "tentative_lines", &tentative_lines,
          [](EkfSnapshot& s, const RowMatrixXd& a) { set_tentative_lines(&s, a); },
          "(t, 2): rho, alpha (map frame)")
      .def_property(
          "tentative_covariance", &tentative_covariance,
          [](EkfSnapshot& s, const DoubleArray& a) { set_tentative_covariance(&s, a); },
          "(t, 2, 2): the covariance of each tentative line's (rho, alpha)")
      .def_readwrite("tentative_counts", &EkfSnapshot::tentative_counts)
      .def_readwrite("tentative_last_seen", &EkfSnapshot::tentative_last_seen)
      .def_readwrite("dormant_ids", &EkfSnapshot::dormant_ids)
      .def_readwrite("dormant_hits", &EkfSnapshot::dormant_hits)
      .def_readwrite("next_id", &EkfSnapshot::next_id)
      .def_readwrite("scan_count", &EkfSnapshot::scan_count)
      .def_readwrite("num_matched_last", &EkfSnapshot::num_matched_last);
  def_pairs(snapshot, "dormant_lines", &EkfSnapshot::dormant_lines, "(d, 2)",
            "(d, 2): each dormant feature's rho, alpha (map frame)");
  def_pairs(snapshot, "feature_facings", &EkfSnapshot::feature_facings, "(n, 2)",
            "(n, 2) or (0, 2): the side each feature faces (a zero row or none: not known)");
  def_pairs(snapshot, "dormant_facings", &EkfSnapshot::dormant_facings, "(d, 2)",
            "(d, 2) or (0, 2): the side each dormant feature faces");

  py::class_<EkfSlam>(m, "EkfSlam")
      .def(py::init([](const EkfConfig& c, double x, double y, double theta) {
             return EkfSlam(c, Pose2(x, y, theta));
           }),
           py::arg("config"), py::arg("x"), py::arg("y"), py::arg("theta"))
      .def(
          "reset", [](EkfSlam& s, double x, double y, double th) { s.reset(Pose2(x, y, th)); },
          py::arg("x"), py::arg("y"), py::arg("theta"), kReleaseGil)
      .def("set_pose", &EkfSlam::set_pose, py::arg("pose"), py::arg("pose_covariance"), kReleaseGil,
           "The robot at pose with this covariance, uncorrelated with the map (kept).")
      .def("replace_covariance", &EkfSlam::replace_covariance, py::arg("features"), py::arg("C"),
           kReleaseGil,
           "The pose's and these features' covariance replaced by C, uncorrelated with the rest.")
      .def("restore_map", &EkfSlam::restore_map, py::arg("map"), kReleaseGil,
           "Every feature back to the snapshot's (same ids), pose-map cross-covariance zero, "
           "tentatives dropped.")
      .def("restore_map_keep_short_term", &EkfSlam::restore_map_keep_short_term, py::arg("map"),
           py::arg("drop_ids"), kReleaseGil,
           "The snapshot's features (the filter's first ones) back to it, uncorrelated with the "
           "pose and the "
           "rest; the features after them kept (short-term) except drop_ids; tentatives kept.")
      .def("predict", &EkfSlam::predict, py::arg("u"), kReleaseGil,
           "Odometry increment [u_x, u_y, u_theta] in the previous frame.")
      .def(
          "observe",
          on_lines([](EkfSlam& s, const std::vector<LineSegment>& lines, const ViewCone* view) {
            return s.observe(lines, view);
          }),
          py::arg("rho"), py::arg("alpha"), py::arg("covariance"), py::arg("endpoints"),
          py::arg("view") = nullptr,
          "Associate, update and augment with robot-frame lines (covariance, endpoints (n, 2, 2)); "
          "view (robot frame) enables pruning.")
      .def("observe_begin",
           on_lines([](EkfSlam& s, const std::vector<LineSegment>& lines, const ViewCone* view) {
             s.observe_begin(lines, view);
           }),
           py::arg("rho"), py::arg("alpha"), py::arg("covariance"), py::arg("endpoints"),
           py::arg("view") = nullptr,
           "Gating, association and the mean update: the pose is the posterior afterwards; "
           "observe_end completes.")
      .def("observe_end", &EkfSlam::observe_end, kReleaseGil,
           "P's update, extents, merging, pruning (observe_begin's view), tentative lines and "
           "augmentation.")
      .def_static("validate_view", &EkfSlam::validate_view, py::arg("view"),
                  "ValueError unless observe_begin would take the view.")
      .def_property_readonly("observe_pending", &EkfSlam::observe_pending)
      .def_property_readonly(
          "state", py::cpp_function([](const EkfSlam& s) { return Eigen::VectorXd(s.state()); },
                                    kReleaseGil))
      .def_property_readonly(
          "covariance",
          py::cpp_function([](const EkfSlam& s) { return Eigen::MatrixXd(s.covariance()); },
                           kReleaseGil))
      .def_property_readonly("pose",
                             [](const EkfSlam& s) { return Eigen::Vector3d(s.state().head<3>()); })
      .def_property_readonly("pose_covariance", &EkfSlam::pose_covariance)
      .def(
          "features",
          [](const EkfSlam& s) {
            return line_arrays(s.num_features(), [&s](int j, LineRow* row) {
              const auto& f = s.features()[static_cast<std::size_t>(j)];
              const int r = 3 + 2 * j;
              *row = LineRow{f.id, s.state().segment<2>(r), s.covariance().block<2, 2>(r, r),
                             f.end0, f.end1};
            });
          },
          "(ids, rho, alpha, covariance (n, 2, 2), extents (n, 2, 2)) in the map frame.")
      .def(
          "tentative_features",
          [](const EkfSlam& s) {
            return line_arrays(s.num_tentative(), [&s](int j, LineRow* row) {
              const auto& t = s.tentatives()[static_cast<std::size_t>(j)];
              *row = LineRow{t.id, t.m, t.C, t.end0, t.end1};
            });
          },
          "Same layout as features().")
      .def_property_readonly("num_features", &EkfSlam::num_features)
      .def_property_readonly("num_tentative", &EkfSlam::num_tentative)
      .def_property_readonly("num_dormant", &EkfSlam::num_dormant)
      .def(
          "dormant_features",
          [](const EkfSlam& s) {
            auto it = s.dormant().begin();
            return line_arrays(s.num_dormant(), [&it](int, LineRow* row) {
              const auto& kv = *it++;
              *row = LineRow{kv.first, kv.second.m, kv.second.C, kv.second.end0, kv.second.end1};
            });
          },
          "The features outside the active window (ids ascending), their stored marginals; "
          "features()' layout.")
      .def_property_readonly("num_matched_last", &EkfSlam::num_matched_last)
      .def_property_readonly("num_motion_checks", &EkfSlam::num_motion_checks)
      .def_property_readonly("num_motion_outliers", &EkfSlam::num_motion_outliers)
      .def_property_readonly("num_noise_floor_updates", &EkfSlam::num_noise_floor_updates)
      .def_property_readonly("num_reentries_held", &EkfSlam::num_reentries_held)
      .def_property_readonly("motion_k_theta_estimate", &EkfSlam::motion_k_theta_estimate)
      .def_property_readonly("entropy", py::cpp_function(&EkfSlam::entropy, kReleaseGil))
      .def("snapshot", &EkfSlam::snapshot, kReleaseGil)
      .def("restore", &EkfSlam::restore, py::arg("snapshot"), kReleaseGil);

  m.def(
      "ekf_motion_model",
      [](const Eigen::Vector3d& x_r, const Eigen::Vector3d& u) {
        Eigen::Matrix3d J_f_x, J_f_u;
        const Pose2 x = motion_model(x_r, u, &J_f_x, &J_f_u);
        return py::make_tuple(Eigen::Vector3d(x), J_f_x, J_f_u);
      },
      py::arg("x_r"), py::arg("u"), "(x_r (+) u, J_f_x, J_f_u)");
  m.def(
      "ekf_measurement_model",
      [](const Eigen::Vector3d& x_r, const Eigen::Vector2d& m_j) {
        Eigen::Matrix<double, 2, 3> J_h_xr;
        Eigen::Matrix2d J_h_mj;
        const Eigen::Vector2d z = measurement_model(x_r, m_j, &J_h_xr, &J_h_mj);
        return py::make_tuple(z, J_h_xr, J_h_mj);
      },
      py::arg("x_r"), py::arg("m_j"), "(h(x_r, m_j), J_h_xr, J_h_mj)");
  m.def(
      "ekf_augmentation_model",
      [](const Eigen::Vector3d& x_r, const Eigen::Vector2d& z) {
        Eigen::Matrix<double, 2, 3> J_g_xr;
        Eigen::Matrix2d J_g_z;
        const Eigen::Vector2d mj = augmentation_model(x_r, z, &J_g_xr, &J_g_z);
        return py::make_tuple(mj, J_g_xr, J_g_z);
      },
      py::arg("x_r"), py::arg("z"), "(g(x_r, z), J_g_xr, J_g_z)");
  m.def("ekf_motion_noise", &motion_noise, py::arg("config"), py::arg("u"),
        "Process noise Q of increment u.");
  m.def("chi2_quantile_even", &chi2_quantile_even, py::arg("dof"), py::arg("p"));
}

}  // namespace slam_core_bindings
