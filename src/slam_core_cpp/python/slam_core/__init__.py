"""Typed Python API of ekf_rgbd_slam's C++ core (ROS-free).

The compiled module ``slam_core._core`` is private; use the wrappers here. Every configuration is a frozen
dataclass mirrored field for field by a C++ struct (units in the field comments).
"""

from pkgutil import extend_path

# The compiled _core lives in the build's devel space, the .py files in the source tree: one package, two dirs.
__path__ = extend_path(__path__, __name__)  # noqa: F821

from slam_core.lines import LineExtractor, LineExtractorConfig, LineSet, fit_line_tls  # noqa: E402,F401
from slam_core.ekf import EkfConfig, EkfSlam, FeatureSet, ObserveResult, ViewCone  # noqa: E402,F401
from slam_core.grid import GridConfig, GridInfo, IntegrateResult, OccupancyGrid  # noqa: E402,F401
from slam_core.depth import DepthToScan, DepthToScanConfig, VirtualScan  # noqa: E402,F401
