#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cmath>
#include <memory>
#include <stdexcept>

#include "bindings.hpp"
#include "slam_core/keyframe_backend.hpp"

namespace py = pybind11;
using namespace slam_core;

namespace slam_core_bindings {

void init_backend(py::module_& m) {
  // Pure C++ calls on converted arguments run with the GIL released; the Python wrapper's lock
  // keeps one back end (and the filter it reads or corrects) to one thread at a time.
  const auto kReleaseGil = py::call_guard<py::gil_scoped_release>();
  py::class_<BackendConfig>(m, "BackendConfig")
      .def(py::init<>())
      .def_readwrite("keyframe_distance", &BackendConfig::keyframe_distance)
      .def_readwrite("keyframe_angle", &BackendConfig::keyframe_angle)
      .def_readwrite("keyframe_landmark_change", &BackendConfig::keyframe_landmark_change)
      .def_readwrite("keyframe_cover_distance", &BackendConfig::keyframe_cover_distance)
      .def_readwrite("odometry_var_floor_xy", &BackendConfig::odometry_var_floor_xy)
      .def_readwrite("odometry_var_floor_theta", &BackendConfig::odometry_var_floor_theta)
      .def_readwrite("huber_delta", &BackendConfig::huber_delta)
      .def_readwrite("local_window", &BackendConfig::local_window)
      .def_readwrite("max_iterations", &BackendConfig::max_iterations)
      .def_readwrite("global_every", &BackendConfig::global_every)
      .def_readwrite("global_on_reobservation", &BackendConfig::global_on_reobservation)
      .def_readwrite("global_min_gap", &BackendConfig::global_min_gap)
      .def_readwrite("loop_closure", &BackendConfig::loop_closure)
      .def_readwrite("loop_detect_spacing", &BackendConfig::loop_detect_spacing)
      .def_readwrite("loop_min_travel", &BackendConfig::loop_min_travel)
      .def_readwrite("loop_search_radius", &BackendConfig::loop_search_radius)
      .def_readwrite("loop_search_growth", &BackendConfig::loop_search_growth)
      .def_readwrite("loop_search_radius_max", &BackendConfig::loop_search_radius_max)
      .def_readwrite("loop_search_angle", &BackendConfig::loop_search_angle)
      .def_readwrite("loop_search_angle_sigmas", &BackendConfig::loop_search_angle_sigmas)
      .def_readwrite("loop_search_angle_max", &BackendConfig::loop_search_angle_max)
      .def_readwrite("loop_verify_hypotheses", &BackendConfig::loop_verify_hypotheses)
      .def_readwrite("loop_verify_margin", &BackendConfig::loop_verify_margin)
      .def_readwrite("closure_landmark_medoid", &BackendConfig::closure_landmark_medoid)
      .def_readwrite("closure_undo_outlying_merges", &BackendConfig::closure_undo_outlying_merges)
      .def_readwrite("loop_min_lines", &BackendConfig::loop_min_lines)
      .def_readwrite("loop_gate_confidence", &BackendConfig::loop_gate_confidence)
      .def_readwrite("loop_pose_sigma_xy", &BackendConfig::loop_pose_sigma_xy)
      .def_readwrite("loop_pose_sigma_theta", &BackendConfig::loop_pose_sigma_theta)
      .def_readwrite("loop_line_sides", &BackendConfig::loop_line_sides)
      .def_readwrite("loop_seen_anchors", &BackendConfig::loop_seen_anchors)
      .def_readwrite("loop_extent_margin", &BackendConfig::loop_extent_margin)
      .def_readwrite("loop_verify_tolerance", &BackendConfig::loop_verify_tolerance)
      .def_readwrite("loop_min_score", &BackendConfig::loop_min_score)
      .def_readwrite("loop_min_gain", &BackendConfig::loop_min_gain)
      .def_readwrite("loop_verify_free_space", &BackendConfig::loop_verify_free_space)
      .def_readwrite("loop_confirm_xy", &BackendConfig::loop_confirm_xy)
      .def_readwrite("loop_confirm_theta", &BackendConfig::loop_confirm_theta)
      .def_readwrite("loop_confirmations", &BackendConfig::loop_confirmations)
      .def_readwrite("closure_max_new_outlier_fraction",
                     &BackendConfig::closure_max_new_outlier_fraction)
      .def_readwrite("closure_max_cost_ratio", &BackendConfig::closure_max_cost_ratio)
      .def_readwrite("closure_keep_cost_ratio", &BackendConfig::closure_keep_cost_ratio)
      .def_readwrite("closure_split", &BackendConfig::closure_split)
      .def_readwrite("closure_split_min_run", &BackendConfig::closure_split_min_run)
      .def_readwrite("closure_split_min_offset", &BackendConfig::closure_split_min_offset)
      .def_readwrite("closure_split_max_angle", &BackendConfig::closure_split_max_angle)
      .def_readwrite("closure_split_max_landmarks", &BackendConfig::closure_split_max_landmarks)
      .def_readwrite("rerender_xy", &BackendConfig::rerender_xy)
      .def_readwrite("rerender_theta", &BackendConfig::rerender_theta)
      .def_readwrite("max_keyframes", &BackendConfig::max_keyframes)
      .def_readwrite("scan_link", &BackendConfig::scan_link)
      .def_readwrite("scan_link_sigma", &BackendConfig::scan_link_sigma)
      .def_readwrite("scan_link_resolution", &BackendConfig::scan_link_resolution)
      .def_readwrite("scan_link_window_xy", &BackendConfig::scan_link_window_xy)
      .def_readwrite("scan_link_window_theta", &BackendConfig::scan_link_window_theta)
      .def_readwrite("scan_link_max_range", &BackendConfig::scan_link_max_range)
      .def_readwrite("scan_link_min_overlap", &BackendConfig::scan_link_min_overlap)
      .def_readwrite("scan_link_refine", &BackendConfig::scan_link_refine)
      .def_readwrite("odometry_bias", &BackendConfig::odometry_bias)
      .def_readwrite("odometry_bias_walk", &BackendConfig::odometry_bias_walk)
      .def_readwrite("odometry_bias_prior", &BackendConfig::odometry_bias_prior)
      .def_readwrite("odometry_bias_noise_scale", &BackendConfig::odometry_bias_noise_scale);

  py::class_<BackendState> state(m, "BackendState");
  def_row_blocks(state, "kf_odometry_covariance", &BackendState::kf_odometry_covariance, 3, 3,
                 "(K, 3, 3)");
  def_row_blocks(state, "line_R", &BackendState::line_R, 2, 2, "(L, 2, 2)");
  def_row_blocks(state, "line_ends", &BackendState::line_ends, 2, 2, "(L, 2, 2) robot frame [m]");
  def_row_blocks(state, "landmark_ends", &BackendState::landmark_ends, 2, 2,
                 "(N, 2, 2) map frame [m]");
  state.def(py::init<>())
      .def_readwrite("kf_stamp", &BackendState::kf_stamp)
      .def_readwrite("kf_pose", &BackendState::kf_pose)
      .def_readwrite("kf_filter_pose", &BackendState::kf_filter_pose)
      .def_readwrite("kf_odometry", &BackendState::kf_odometry)

      .def_readwrite("kf_path_length", &BackendState::kf_path_length)
      .def_readwrite("kf_num_lines", &BackendState::kf_num_lines)
      .def_readwrite("kf_num_ranges", &BackendState::kf_num_ranges)
      .def_readwrite("kf_scan_geometry", &BackendState::kf_scan_geometry)
      .def_readwrite("kf_scan_mount", &BackendState::kf_scan_mount)
      .def_readwrite("line_landmark", &BackendState::line_landmark)
      .def_readwrite("line_z", &BackendState::line_z)

      .def_readwrite("line_loop", &BackendState::line_loop)
      .def_readwrite("scan_ranges_mm", &BackendState::scan_ranges_mm)
      .def_readwrite("landmark_id", &BackendState::landmark_id)
      .def_readwrite("landmark_m", &BackendState::landmark_m)

      .def_readwrite("landmark_keyframes", &BackendState::landmark_keyframes)
      .def_readwrite("alias", &BackendState::alias)
      .def_readwrite("record_stamp", &BackendState::record_stamp)
      .def_readwrite("record_keyframe", &BackendState::record_keyframe)
      .def_readwrite("record_relative", &BackendState::record_relative)
      .def_readwrite("since", &BackendState::since)
      .def_readwrite("since_covariance", &BackendState::since_covariance)
      .def_readwrite("scalars", &BackendState::scalars)
      .def_readwrite("flags", &BackendState::flags);

  py::class_<BundleJob>(m, "BundleJob")
      .def_readonly("num_keyframes", &BundleJob::num_keyframes)
      .def_readonly("global_", &BundleJob::global)
      .def_readonly("detect_loop", &BundleJob::detect_loop)
      .def_property_readonly("num_solved", [](const BundleJob& j) { return j.keyframes.size(); });

  py::class_<LoopClosure>(m, "LoopClosure")
      .def_readonly("accepted", &LoopClosure::accepted)
      .def_readonly("proposed", &LoopClosure::proposed)
      .def_readonly("keyframe", &LoopClosure::keyframe)
      .def_property_readonly("pose", [](const LoopClosure& l) { return Eigen::Vector3d(l.pose); })
      .def_property_readonly("correction",
                             [](const LoopClosure& l) { return Eigen::Vector3d(l.correction); })
      .def_readonly("num_lines", &LoopClosure::num_lines)
      .def_readonly("score", &LoopClosure::score)
      .def_readonly("score_at_estimate", &LoopClosure::score_at_estimate)
      .def_readonly("confirmations", &LoopClosure::confirmations)
      .def_readonly("anchor_keyframe", &LoopClosure::anchor_keyframe)
      .def_readonly("associations", &LoopClosure::associations);

  py::class_<BundleResult>(m, "BundleResult")
      .def_readonly("num_keyframes", &BundleResult::num_keyframes)
      .def_readonly("loop", &BundleResult::loop)
      .def_readonly("global_", &BundleResult::global)
      .def_readonly("converged", &BundleResult::converged)
      .def_readonly("iterations", &BundleResult::iterations)
      .def_readonly("initial_cost", &BundleResult::initial_cost)
      .def_readonly("final_cost", &BundleResult::final_cost)
      .def_readonly("num_observations", &BundleResult::num_observations)
      .def_readonly("num_outliers", &BundleResult::num_outliers)
      .def_readonly("outlier_lines", &BundleResult::outlier_lines)
      .def_readonly("outlier_landmarks", &BundleResult::outlier_landmarks)
      .def_property_readonly("marginal_keyframes",
                             [](const BundleResult& r) { return r.marginal.keyframes; })
      .def_property_readonly("marginal_poses",
                             [](const BundleResult& r) { return r.marginal.poses; })
      .def_property_readonly("marginal_landmarks",
                             [](const BundleResult& r) { return r.marginal.landmark_ids; })
      .def_property_readonly("marginal_means",
                             [](const BundleResult& r) { return r.marginal.means; })
      .def_property_readonly("marginal_covariance",
                             [](const BundleResult& r) { return r.marginal.covariance; })
      .def_readonly("marginal_failed", &BundleResult::marginal_failed)
      .def_property_readonly("num_solved", [](const BundleResult& r) { return r.indices.size(); });

  py::class_<BackendCorrection>(m, "BackendCorrection")
      .def_readonly("applied", &BackendCorrection::applied)
      .def_readonly("max_shift_xy", &BackendCorrection::max_shift_xy)
      .def_readonly("max_shift_theta", &BackendCorrection::max_shift_theta)
      .def_readonly("rerender", &BackendCorrection::rerender)
      .def_readonly("merges", &BackendCorrection::merges);

  py::class_<BackendCounters>(m, "BackendCounters")
      .def_readonly("keyframes_dropped", &BackendCounters::keyframes_dropped)
      .def_readonly("keyframes_culled", &BackendCounters::keyframes_culled)
      .def_readonly("loops_proposed", &BackendCounters::loops_proposed)
      .def_readonly("loops_accepted", &BackendCounters::loops_accepted)
      .def_readonly("loops_rejected", &BackendCounters::loops_rejected)
      .def_readonly("loops_rolled_back", &BackendCounters::loops_rolled_back)
      .def_readonly("closure_merges_undone", &BackendCounters::closure_merges_undone)
      .def_readonly("solves", &BackendCounters::solves)
      .def_readonly("marginal_feedbacks", &BackendCounters::marginal_feedbacks)
      .def_readonly("marginals_failed", &BackendCounters::marginals_failed);

  /// The keyframes' poses and scans at one instant, for a render on another thread.
  struct RenderJob {
    std::size_t first = 0;
    std::vector<Pose2> poses;
    std::vector<std::shared_ptr<const CompactScan>> scans;
  };
  py::class_<RenderJob>(m, "RenderJob")
      .def_readonly("first", &RenderJob::first)
      .def_property_readonly("num_keyframes", [](const RenderJob& j) { return j.poses.size(); });

  py::class_<KeyframeBackend>(m, "KeyframeBackend")
      .def(py::init<const BackendConfig&, const EkfConfig&>(), py::arg("config"),
           py::arg("ekf_config"))
      .def(
          "add_scan",
          [](KeyframeBackend& b, double stamp, const Eigen::Vector3d& u, const EkfSlam& ekf,
             const Eigen::VectorXd& rho, const Eigen::VectorXd& alpha,
             const DoubleArray& covariance, const DoubleArray& endpoints,
             const std::vector<int>& matched_lines, const std::vector<std::int64_t>& matched_ids,
             const std::vector<std::int64_t>& merged_ids,
             const std::vector<std::int64_t>& promoted_ids,
             py::array_t<float, py::array::c_style | py::array::forcecast> ranges, double angle_min,
             double angle_increment, double range_min, double range_max, double mount_x,
             double mount_y, double mount_theta, bool upside_down) {
            if (ranges.ndim() != 1)
              throw std::invalid_argument("add_scan: ranges must be a 1-D array");
            if (matched_lines.size() != matched_ids.size()) {
              throw std::invalid_argument("add_scan: one feature id per matched line");
            }
            ObserveResult observed;
            observed.matched_lines = matched_lines;
            observed.matched_feature_ids = matched_ids;
            observed.merged_ids = merged_ids;
            observed.promoted_ids = promoted_ids;
            const std::vector<float> r = copy_1d(ranges);
            const std::vector<LineSegment> lines = unpack_lines(rho, alpha, covariance, endpoints);
            py::gil_scoped_release release;  // pure C++ below; the result is a bool
            return b.add_scan(stamp, u, ekf, lines, observed, r.data(), r.size(),
                              ScanGeometry{angle_min, angle_increment, range_min, range_max},
                              SensorMount{mount_x, mount_y, mount_theta, upside_down});
          },
          py::arg("stamp"), py::arg("u"), py::arg("ekf"), py::arg("rho"), py::arg("alpha"),
          py::arg("covariance"), py::arg("endpoints"), py::arg("matched_lines"),
          py::arg("matched_feature_ids"), py::arg("merged_ids"), py::arg("promoted_ids"),
          py::arg("ranges"), py::arg("angle_min"), py::arg("angle_increment"), py::arg("range_min"),
          py::arg("range_max"), py::arg("mount_x"), py::arg("mount_y"), py::arg("mount_theta"),
          py::arg("upside_down"),
          "One processed scan (after observe_end); True when it became a keyframe.")
      .def("make_job", &KeyframeBackend::make_job, py::arg("global_"), py::arg("detect") = true,
           py::arg("max_iterations") = 0, py::arg("marginals") = false,
           py::arg("marginal_landmarks") = std::vector<std::int64_t>(),
           py::arg("marginal_keyframes") = std::vector<int>(), kReleaseGil)
      .def("apply", &KeyframeBackend::apply, py::arg("result"), kReleaseGil)
      .def("finish_closure", &KeyframeBackend::finish_closure, py::arg("before"), py::arg("after"),
           kReleaseGil)
      .def("split_for_closure", &KeyframeBackend::split_for_closure, py::arg("after"), kReleaseGil)
      .def("propose_closure", &KeyframeBackend::propose_closure, py::arg("keyframe"),
           py::arg("pose"), py::arg("associations"), kReleaseGil,
           "A loop closure from outside the detector, applied tentatively; check it as a detected "
           "one")
      .def_property_readonly("closure_pending", &KeyframeBackend::closure_pending)
      .def_property_readonly("last_closure_check", &KeyframeBackend::last_closure_check)
      .def_property_readonly("last_closure_splits", &KeyframeBackend::last_closure_splits)
      .def("split_landmarks", &KeyframeBackend::split_landmarks, py::arg("solved"),
           py::arg("split"), kReleaseGil,
           "closure_split's search on a global solve of the store: (landmark, new id, "
           "observations) of each split; with split, made")
      .def(
          "correct_filter",
          [](KeyframeBackend& b, EkfSlam& ekf, const BackendCorrection& c) {
            b.correct_filter(&ekf, c);
          },
          py::arg("ekf"), py::arg("correction"), kReleaseGil)
      .def_property_readonly("global_due", &KeyframeBackend::global_due)
      .def_property_readonly("counters", &KeyframeBackend::counters)
      .def_property_readonly("num_keyframes",
                             [](const KeyframeBackend& b) { return b.keyframes().size(); })
      .def_property_readonly("num_landmarks",
                             [](const KeyframeBackend& b) { return b.landmarks().size(); })
      .def("trajectory", &KeyframeBackend::trajectory, kReleaseGil,
           "(n, 4): stamp, x, y, theta of every scan")
      .def(
          "keyframe_poses",
          [](const KeyframeBackend& b) {
            RowMatrixXd out(static_cast<Eigen::Index>(b.keyframes().size()), 4);
            for (std::size_t k = 0; k < b.keyframes().size(); ++k) {
              const Keyframe& kf = b.keyframes()[k];
              out.row(static_cast<Eigen::Index>(k)) << kf.stamp, kf.pose(0), kf.pose(1), kf.pose(2);
            }
            return out;
          },
          kReleaseGil, "(K, 4): stamp, x, y, theta of every keyframe")
      .def(
          "landmarks",
          [](const KeyframeBackend& b) {
            const Eigen::Index n = static_cast<Eigen::Index>(b.landmarks().size());
            Eigen::Matrix<std::int64_t, Eigen::Dynamic, 1> ids(n);
            RowMatrixXd m(n, 2);
            std::vector<Eigen::Matrix2d> ends;
            ends.reserve(static_cast<std::size_t>(n));
            Eigen::Index i = 0;
            for (const auto& kv : b.landmarks()) {
              ids(i) = kv.first;
              m.row(i) << kv.second.m(0), kv.second.m(1);
              ends.push_back(segment_rows(kv.second.end0, kv.second.end1));
              ++i;
            }
            const auto ext = stack_2x2(ends.size(), [&](std::size_t k) { return ends[k]; });
            return py::make_tuple(ids, m, ext);
          },
          "(ids (n,), (rho, alpha) (n, 2), extents (n, 2, 2)) [map]")
      .def("resolve", &KeyframeBackend::resolve, py::arg("id"))
      .def_property_readonly("scan_bytes", &KeyframeBackend::scan_bytes)
      .def(
          "render_job",
          [](const KeyframeBackend& b, std::size_t first) {
            RenderJob j;
            j.first = first;
            for (std::size_t k = first; k < b.keyframes().size(); ++k) {
              j.poses.push_back(b.keyframes()[k].pose);
              j.scans.push_back(b.keyframes()[k].scan);
            }
            return j;
          },
          py::arg("first") = 0, kReleaseGil,
          "Poses and (shared) scans of keyframes first.. for a render on another thread")
      .def("reset", &KeyframeBackend::reset, kReleaseGil)
      .def("export_state", &KeyframeBackend::export_state, kReleaseGil,
           "The whole store as a BackendState (flat arrays)")
      .def("import_state", &KeyframeBackend::import_state, py::arg("state"), kReleaseGil,
           "Replace the whole store (ValueError naming the inconsistent field, store unchanged)")
      .def("start_session", &KeyframeBackend::start_session, kReleaseGil,
           "The next scan is a keyframe loosely linked to the previous one (a new session on the "
           "map)");

  m.def("solve_bundle", &solve_bundle, py::arg("job"), kReleaseGil,
        "The bundle adjustment of a job (loop detection first); releases the GIL.");
  m.def(
      "render_keyframes",
      [](const GridConfig& config, const RenderJob& job) {
        return render_keyframes(config, job.poses, job.scans);
      },
      py::arg("config"), py::arg("job"), kReleaseGil,
      "A fresh grid with the job's keyframe scans integrated at their poses; releases the GIL.");
  m.def(
      "integrate_keyframes",
      [](OccupancyGrid& grid, const RenderJob& job) {
        for (std::size_t k = 0; k < job.poses.size(); ++k) {
          if (!job.scans[k]) continue;
          const std::vector<float> r = job.scans[k]->ranges();
          grid.integrate_scan(job.poses[k], r.data(), r.size(), job.scans[k]->geometry,
                              job.scans[k]->mount);
        }
      },
      py::arg("grid"), py::arg("job"), kReleaseGil,
      "The job's keyframe scans added to an existing grid; releases the GIL.");
  m.def(
      "closure_holds", &closure_holds, py::arg("new_outliers"), py::arg("num_observations"),
      py::arg("cost_per_obs_before"), py::arg("cost_per_obs_after"), py::arg("config"),
      "finish_closure's consistency test of a closure's global solve against the one without it.");
  m.def(
      "match_scans",
      [](const std::vector<float>& reference, const std::vector<float>& scan, double angle_min,
         double angle_increment, double range_min, double range_max, const Eigen::Vector3d& guess,
         const BackendConfig& config) {
        // Both scans from one sensor at the robot's origin: compacted as keyframe scans are.
        const ScanGeometry geometry{angle_min, angle_increment, range_min, range_max};
        auto compact = [&](const std::vector<float>& r) {
          return CompactScan::from_ranges(r.data(), r.size(), geometry, SensorMount{});
        };
        ScanLink l;
        {
          py::gil_scoped_release release;
          l = match_scans(compact(reference), compact(scan), guess, config);
        }
        return py::make_tuple(l.valid, Eigen::Vector3d(l.relative), Eigen::Matrix3d(l.covariance),
                              l.overlap);
      },
      py::arg("reference"), py::arg("scan"), py::arg("angle_min"), py::arg("angle_increment"),
      py::arg("range_min"), py::arg("range_max"), py::arg("guess"), py::arg("config"),
      "Scan link: (valid, pose of scan in reference's frame, covariance, overlap).");
  m.def(
      "loop_verify_score",
      [](const std::vector<float>& scan, const Eigen::Vector3d& x,
         const std::vector<std::vector<float>>& old_scans,
         const std::vector<Eigen::Vector3d>& old_poses, double angle_min, double angle_increment,
         double range_min, double range_max, const BackendConfig& config) {
        // All scans from one sensor at the robot's origin: compacted as keyframe scans are.
        const ScanGeometry geometry{angle_min, angle_increment, range_min, range_max};
        auto compact = [&](const std::vector<float>& r) {
          return std::make_shared<const CompactScan>(
              CompactScan::from_ranges(r.data(), r.size(), geometry, SensorMount{}));
        };
        std::vector<std::shared_ptr<const CompactScan>> olds;
        for (const auto& r : old_scans) olds.push_back(compact(r));
        std::vector<Pose2> poses(old_poses.begin(), old_poses.end());
        return loop_verify_score(x, *compact(scan), poses, olds, config);
      },
      py::arg("scan"), py::arg("pose"), py::arg("old_scans"), py::arg("old_poses"),
      py::arg("angle_min"), py::arg("angle_increment"), py::arg("range_min"), py::arg("range_max"),
      py::arg("config"), "Loop verification score of a scan at a map pose against old scans.");
  m.def(
      "backend_odometry_residual",
      [](const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& u) {
        Eigen::Matrix3d J_r_a, J_r_b;
        const Eigen::Vector3d r = odometry_residual(a, b, u, &J_r_a, &J_r_b);
        return py::make_tuple(r, J_r_a, J_r_b);
      },
      py::arg("a"), py::arg("b"), py::arg("u"),
      "(r, J_r_a, J_r_b) of the odometry factor (unwhitened)");
  m.def(
      "backend_line_residual",
      [](const Eigen::Vector3d& x, const Eigen::Vector2d& mj, const Eigen::Vector2d& z) {
        Eigen::Matrix<double, 2, 3> J_r_x;
        Eigen::Matrix2d J_r_m;
        const Eigen::Vector2d r = line_residual(x, mj, z, &J_r_x, &J_r_m);
        return py::make_tuple(r, J_r_x, J_r_m);
      },
      py::arg("x"), py::arg("m_j"), py::arg("z"),
      "(r, J_r_x, J_r_m) of the line factor (unwhitened)");
}

}  // namespace slam_core_bindings
