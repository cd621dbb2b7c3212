"""The saved map: one save set PREFIX.pgm + PREFIX.yaml (map_saver's format, map_server serves it) + PREFIX.slam.npz
+ PREFIX.manifest.json (sha256 of each), written atomically by saveset.write_set.

PREFIX.slam.npz (numpy .npz, no pickles), format_version FORMAT_VERSION:
  format_version   int, this module's FORMAT_VERSION
  ekf_config_json  the filter's config when saved (informative: a loading run uses its own)
  ekf/<field>      the whole filter (slam_core.ekf.EkfSlam.get_snapshot: landmark lines, covariance, extents;
                   the active features' dense covariance, the dormant ones' 2x2 marginals in ekf/dormant_*)
  has_backend      1 when the keyframe store follows
  kf/<field>       the whole keyframe store (slam_core.backend.STATE_FIELDS: poses, compact scans, associations)
  grid_config_json the grid's GridConfig (resolution, extent, max_urange, ...)
  grid/data, grid/info  the published occupancy (int8 row-major; width, height, resolution, origin_x, origin_y)

Version 2 stores 2x2 blocks as (n, 2, 2) (ekf/feature_extents, ekf/tentative_extents,
ekf/tentative_covariance, kf/line_R, kf/line_ends, kf/landmark_ends; kf/kf_odometry_covariance
(n, 3, 3)) and ekf/tentative_lines as (t, 2). Version 1 files (the same numbers as (n, 4) / (n, 9)
rows, ekf/tentative_lines (t, 5) = rho, alpha, var_rho, cov_rho_alpha, var_alpha) still load:
set_snapshot and import_state take them.

Version 3 saves the features outside the active window as ekf/dormant_ids, dormant_lines (d, 2),
dormant_covariance (d, 2, 2), dormant_extents (d, 2, 2), dormant_hits: O(d) bytes instead of a dense
covariance over every feature (3.2 GB at 10 000 landmarks). ekf/state and ekf/covariance hold the active
features only. Versions 1 and 2 (every feature in ekf/state and ekf/covariance, the dormant ones uncorrelated)
still load: set_snapshot takes them without the dormant_* fields. ekf/feature_facings (n, 2) and ekf/dormant_facings
(d, 2), the side each line was seen from (ekf/line_sides), are optional within version 3: without them the sides
are not known and each feature's next match sets its own; the checksum leaves them out (they follow the matches).

load() checks the manifest (when present), the version and every field before anything is built; any problem is
a MapFileError "PATH: what is wrong". The caller replaces its state only with a complete load.
"""

import collections
import dataclasses
import hashlib
import json
import os
import zipfile

import numpy as np

from slam_core.backend import STATE_FIELDS
from slam_core.grid import GridConfig, GridInfo

from ekf_rgbd_slam import mapio, saveset

FORMAT_VERSION = 3
READABLE_VERSIONS = (1, 2, 3)
SUFFIX = ".slam.npz"


class MapFileError(ValueError):
    """A saved map that cannot be used; the message names the file and what is wrong."""


class SavedMap(collections.namedtuple("SavedMap", "path ekf backend grid_config occupancy")):
    """A loaded map: ekf the filter snapshot (dict), backend the keyframe store (dict) or None, grid_config a
    GridConfig, occupancy (data int8, GridInfo)."""


def prefix_of(path):
    """The save set's prefix of PREFIX, PREFIX.slam.npz, PREFIX.yaml or PREFIX.pgm."""
    for suffix in (SUFFIX, ".yaml", ".pgm", saveset.MANIFEST_SUFFIX):
        if path.endswith(suffix):
            return path[: -len(suffix)]
    return path


def map_arrays(slam_snapshot, ekf_config, backend_state, grid_config, occupancy):
    """The arrays of PREFIX.slam.npz."""
    data, info = occupancy
    arrays = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "ekf_config_json": np.array(json.dumps(dataclasses.asdict(ekf_config))),
        "has_backend": np.array(int(backend_state is not None), dtype=np.int64),
        "grid_config_json": np.array(json.dumps(dataclasses.asdict(grid_config))),
        "grid/data": np.asarray(data, dtype=np.int8),
        "grid/info": np.array(
            [info.width, info.height, info.resolution, info.origin_x, info.origin_y], dtype=np.float64
        ),
    }
    arrays.update({"ekf/" + k: np.asarray(v) for k, v in slam_snapshot.items()})
    if backend_state is not None:
        arrays.update({"kf/" + k: v for k, v in backend_state.items()})
    return arrays


def checksum(arrays, prefixes=("ekf/", "kf/", "grid/")):
    """sha256 over the map's arrays whose names start with one of prefixes (the robot pose excluded: ekf/state's
    first three entries and ekf/covariance's first three rows and columns move while localizing)."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        if not name.startswith(prefixes):
            continue
        value = np.ascontiguousarray(arrays[name])
        if name == "ekf/state":
            value = value[3:]
        elif name == "ekf/covariance":
            value = np.ascontiguousarray(value[3:, 3:])
        elif name in (
            "ekf/scan_count",
            "ekf/num_matched_last",
            "ekf/next_id",
            "ekf/tentative_ids",
            "ekf/tentative_lines",
            "ekf/tentative_covariance",
            "ekf/tentative_extents",
            "ekf/tentative_counts",
            "ekf/tentative_last_seen",
            "ekf/feature_facings",
            "ekf/dormant_facings",
        ):
            continue  # bookkeeping of the scans, not the map (a facing follows its feature's last match)
        digest.update(name.encode())
        digest.update(str(value.dtype).encode() + str(value.shape).encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


def writers(prefix, arrays, occupancy):
    """{suffix: write(path)} of the save set, for saveset.write_set."""
    data, info = occupancy
    pgm, text = mapio.map_file_contents(
        prefix, data, info.width, info.height, info.resolution, info.origin_x, info.origin_y
    )

    def write_npz(path):
        with open(path, "wb") as f:
            np.savez(f, **arrays)

    return {
        ".pgm": lambda path: _write_bytes(path, pgm),
        ".yaml": lambda path: _write_bytes(path, text),
        SUFFIX: write_npz,
    }


def save(prefix, arrays, occupancy):
    """Write the save set atomically; returns the paths written."""
    return saveset.write_set(prefix, writers(prefix, arrays, occupancy))


def _write_bytes(path, data):
    with open(path, "wb") as f:
        f.write(data)


def load(path):
    """The SavedMap at path (a prefix or any file of the set); MapFileError naming the file for anything wrong."""
    prefix = prefix_of(os.path.abspath(os.path.expanduser(path)))
    npz = prefix + SUFFIX
    if not os.path.exists(npz):
        raise MapFileError(
            "%s: no such file (map/load_path names a map saved by ~save_map or the offline runner)" % npz
        )
    if os.path.exists(prefix + saveset.MANIFEST_SUFFIX):
        try:
            bad = saveset.check_set(prefix)
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise MapFileError("%s%s: unreadable manifest (%s)" % (prefix, saveset.MANIFEST_SUFFIX, err)) from None
        if bad:
            raise MapFileError(
                "%s: corrupt or changed since it was saved (sha256 differs from %s%s for %s)"
                % (npz, os.path.basename(prefix), saveset.MANIFEST_SUFFIX, ", ".join(bad))
            )
    try:
        with np.load(npz, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zipfile.LargeZipFile) as err:
        raise MapFileError("%s: truncated or not a saved map (%s: %s)" % (npz, type(err).__name__, err)) from None
    if "format_version" not in arrays:
        raise MapFileError("%s: not a saved map (no format_version)" % npz)
    version = arrays["format_version"]
    readable = version.shape == () and version.dtype.kind in "iu" and int(version) in READABLE_VERSIONS
    if not readable:
        raise MapFileError(
            "%s: format version %s, this build reads version %d (and 1, 2)"
            % (npz, version.tolist() if version.dtype.kind in "biuf" else version.dtype, FORMAT_VERSION)
        )
    try:
        ekf = {k[4:]: v for k, v in arrays.items() if k.startswith("ekf/")}
        backend = None
        if int(arrays["has_backend"]):
            backend = {k[3:]: v for k, v in arrays.items() if k.startswith("kf/")}
            missing = sorted(set(STATE_FIELDS) - set(backend))
            if missing:
                raise MapFileError("%s: keyframe store incomplete (missing kf/%s)" % (npz, ", kf/".join(missing)))
        grid_config = GridConfig(**json.loads(str(arrays["grid_config_json"])))
        info_row = arrays["grid/info"]
        width, height = int(info_row[0]), int(info_row[1])
        grid_data = arrays["grid/data"]
        if grid_data.dtype != np.int8 or grid_data.size != width * height:
            raise MapFileError(
                "%s: grid/data must be %d x %d int8 cells, is %s %s"
                % (npz, width, height, grid_data.dtype, grid_data.shape)
            )
        info = GridInfo(width, height, float(info_row[2]), float(info_row[3]), float(info_row[4]))
    except KeyError as err:
        raise MapFileError("%s: missing field %s" % (npz, err)) from None
    except (TypeError, ValueError, IndexError) as err:
        if isinstance(err, MapFileError):
            raise
        raise MapFileError("%s: bad field (%s)" % (npz, err)) from None
    return SavedMap(npz, ekf, backend, grid_config, (grid_data, info))
