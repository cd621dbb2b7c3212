"""map_saver-format map files (NAME.pgm + NAME.yaml), written atomically, and the map_server reading rule; the
package's atomic file writer (atomic_path, atomic_write), which every file we write goes through.

map_saver (map_server, noetic-devel): P5 PGM, first image row = top of the map; cell -> pixel:
0..25 (free) -> 254, >= 65 (occupied) -> 0, anything else including -1 (unknown) -> 205. YAML keys: image,
resolution, origin [x, y, yaw], negate 0, occupied_thresh 0.65, free_thresh 0.196. We write `image` relative to
the YAML file (map_server resolves it against the YAML's folder), so the pair can be moved together.
"""

import contextlib
import os

import numpy as np
import yaml

from ekf_rgbd_slam import saveset

FREE_MAX = 25  # map_saver's threshold_free
OCCUPIED_MIN = 65  # map_saver's threshold_occupied


@contextlib.contextmanager
def atomic_path(path, reserve=True):
    """The package's one atomic writer: yields a temp path next to `path` (saveset.temp_path) for the caller to
    write the whole file to; then fsyncs it, gives it the mode open() would give it (0644 under umask 022, as
    map_saver's) and moves it onto `path` (os.replace): readers never see half a file. On an error the temp file is
    removed and `path` is left as it was. reserve=False: the temp file is not created, only named (for writers
    that refuse an existing file, as rosbags' Writer does)."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = saveset.temp_path(path)
    if not reserve:
        os.unlink(tmp)
    try:
        yield tmp
        saveset.fsync_path(tmp)
        os.chmod(tmp, saveset.file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write(path, data, mode="wb"):
    """Write `data` (bytes, or str with mode "w") to `path` atomically (atomic_path)."""
    with atomic_path(path) as tmp:
        with open(tmp, mode) as f:
            f.write(data)


def _pgm_lookup():
    """map_saver's pixel of every int8 occupancy value, indexed by the value's byte (uint8 view)."""
    values = np.arange(256, dtype=np.uint8).view(np.int8).astype(np.int16)
    lut = np.full(256, 205, dtype=np.uint8)
    lut[(values >= 0) & (values <= FREE_MAX)] = 254
    lut[values >= OCCUPIED_MIN] = 0
    return lut


_PGM_LOOKUP = _pgm_lookup()


def occupancy_to_pgm_pixels(data, width, height, out=None):
    """OccupancyGrid data (row-major, row 0 at the bottom) -> (height, width) uint8 image, row 0 at the top.
    int8 data (the grid's own) goes through a 256-entry table, a block of rows at a time, into `out` (a (height, width) uint8 array,
    or a new one): no int16 copy or masks of the whole grid (a campus grid has 15 M cells)."""
    cells = np.asarray(data)
    if cells.dtype == np.int8:
        cells = cells.reshape(height, width)[::-1].view(np.uint8)
        if out is None:
            out = np.empty((height, width), dtype=np.uint8)
        rows = max(1, (1 << 20) // max(1, width))  # a block of rows at a time: indexing casts to intp (8 bytes)
        for r in range(0, height, rows):
            out[r : r + rows] = _PGM_LOOKUP[cells[r : r + rows]]
        return out
    cells = np.asarray(data, dtype=np.int16).reshape(height, width)
    pixels = np.full(cells.shape, 205, dtype=np.uint8)
    pixels[(cells >= 0) & (cells <= FREE_MAX)] = 254
    pixels[cells >= OCCUPIED_MIN] = 0
    if out is None:
        return pixels[::-1]
    out[...] = pixels[::-1]
    return out


def map_file_contents(prefix, data, width, height, resolution, origin_x, origin_y, origin_yaw=0.0):
    """(PREFIX.pgm bytes, PREFIX.yaml bytes) exactly as map_saver writes them. The PGM is one bytearray the pixels
    are written into (no copies of the image beside it)."""
    header = ("P5\n# CREATOR: map_saver.cpp %.3f m/pix\n%d %d\n255\n" % (resolution, width, height)).encode("ascii")
    pgm = bytearray(len(header) + width * height)
    pgm[: len(header)] = header
    pixels = np.frombuffer(pgm, dtype=np.uint8, count=width * height, offset=len(header)).reshape(height, width)
    occupancy_to_pgm_pixels(data, width, height, out=pixels)
    text = (
        "image: %s\nresolution: %f\norigin: [%f, %f, %f]\nnegate: 0\noccupied_thresh: 0.65\n" "free_thresh: 0.196\n\n"
    ) % (os.path.basename(prefix) + ".pgm", resolution, origin_x, origin_y, origin_yaw)
    return pgm, text.encode("ascii")


def save_map(prefix, data, width, height, resolution, origin_x, origin_y, origin_yaw=0.0):
    """Write PREFIX.pgm and PREFIX.yaml exactly as map_saver does; returns (pgm_path, yaml_path)."""
    pgm, text = map_file_contents(prefix, data, width, height, resolution, origin_x, origin_y, origin_yaw)
    atomic_write(prefix + ".pgm", pgm)
    atomic_write(prefix + ".yaml", text)
    return prefix + ".pgm", prefix + ".yaml"


def read_pgm(path):
    """A binary (P5) PGM as a (height, width) uint8 array."""
    with open(path, "rb") as f:
        raw = f.read()
    tokens, pos = [], 0
    while len(tokens) < 4:
        while raw[pos : pos + 1].isspace():
            pos += 1
        if raw[pos : pos + 1] == b"#":
            pos = raw.index(b"\n", pos) + 1
            continue
        end = pos
        while not raw[end : end + 1].isspace():
            end += 1
        tokens.append(raw[pos:end])
        pos = end
    if tokens[0] != b"P5":
        raise ValueError("%s: not a binary PGM (P5)" % path)
    width, height, maxval = int(tokens[1]), int(tokens[2]), int(tokens[3])
    pixels = np.frombuffer(raw[pos + 1 : pos + 1 + width * height], dtype=np.uint8)
    if maxval != 255 or pixels.size != width * height:
        raise ValueError("%s: truncated or not 8-bit" % path)
    return pixels.reshape(height, width)


def load_map_as_map_server(yaml_path):
    """Read a map pair the way map_server (trinary mode) does: returns (data int8 row-major bottom row first,
    width, height, resolution, origin [x, y, yaw])."""
    with open(yaml_path) as f:
        meta = yaml.safe_load(f)
    for key in ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"):
        if key not in meta:
            raise ValueError("%s: missing key %r" % (yaml_path, key))
    image = meta["image"]
    if not os.path.isabs(image):
        image = os.path.join(os.path.dirname(os.path.abspath(yaml_path)), image)
    pixels = read_pgm(image).astype(np.float64)
    occ = (255.0 - pixels) / 255.0 if not meta["negate"] else pixels / 255.0
    cells = np.full(occ.shape, -1, dtype=np.int8)
    cells[occ > meta["occupied_thresh"]] = 100
    cells[occ < meta["free_thresh"]] = 0
    height, width = cells.shape
    return cells[::-1].reshape(-1), width, height, float(meta["resolution"]), [float(v) for v in meta["origin"]]
