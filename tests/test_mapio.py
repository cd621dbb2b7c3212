"""map_saver-format output: exact bytes and the map_server reading rule."""

import os
import stat

import numpy as np
import pytest
import yaml

from ekf_rgbd_slam import mapio, saveset


def test_pgm_and_yaml_are_map_saver_format(tmp_path):
    width, height = 4, 3
    cells = np.array(
        [
            [-1, 0, 25, 26],  # bottom row (y = 0)
            [64, 65, 100, 0],
            [100, -1, -1, 0],
        ],
        dtype=np.int8,
    )  # top row
    pgm, yml = mapio.save_map(str(tmp_path / "m"), cells.ravel(), width, height, 0.05, -1.5, 2.25, 0.0)
    raw = open(pgm, "rb").read()
    header = b"P5\n# CREATOR: map_saver.cpp 0.050 m/pix\n4 3\n255\n"
    assert raw.startswith(header)
    pixels = np.frombuffer(raw[len(header) :], dtype=np.uint8).reshape(height, width)
    # First image row is the top of the map.
    assert pixels.tolist() == [[0, 205, 205, 254], [205, 0, 0, 254], [205, 254, 254, 205]]
    meta = yaml.safe_load(open(yml))
    assert meta == {
        "image": "m.pgm",
        "resolution": 0.05,
        "origin": [-1.5, 2.25, 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    assert open(yml).read().startswith("image: m.pgm\nresolution: 0.050000\norigin: [-1.500000, 2.250000, 0.000000]")


def test_round_trip_through_map_server_rule(tmp_path):
    rng = np.random.default_rng(3)
    width, height = 37, 21
    cells = rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=width * height)
    _, yml = mapio.save_map(str(tmp_path / "sub" / "map"), cells, width, height, 0.1, 0.0, 0.0)
    data, w, h, res, origin = mapio.load_map_as_map_server(yml)
    assert (w, h, res, origin) == (width, height, 0.1, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(data, cells)


def test_atomic_write_replaces_and_leaves_no_temp(tmp_path):
    path = tmp_path / "f.txt"
    mapio.atomic_write(str(path), b"old")
    mapio.atomic_write(str(path), b"new")
    assert path.read_bytes() == b"new"
    assert os.listdir(tmp_path) == ["f.txt"]


def test_atomic_path_failure_keeps_the_old_file_and_no_temp(tmp_path):
    path = tmp_path / "f.bag"
    mapio.atomic_write(str(path), b"old")
    with pytest.raises(RuntimeError):
        with mapio.atomic_path(str(path), reserve=False) as tmp:
            assert not os.path.exists(tmp)  # only named: a writer that refuses an existing file can take it
            with open(tmp, "wb") as f:
                f.write(b"half")
            raise RuntimeError("killed half-way")
    assert path.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["f.bag"]
    assert stat.S_IMODE(os.stat(str(path)).st_mode) == saveset.file_mode()  # as open() gives, not mkstemp's 0600


@pytest.mark.parametrize("dtype", [np.int8, np.int64])
def test_pgm_pixels_of_every_value_and_row_blocks(dtype):
    """Every occupancy value -128..127 (int8, through the lookup table in blocks of rows; int64 the general path)
    gets map_saver's pixel (254 free <= 25, 0 occupied >= 65, else 205), rows flipped; the PGM is header + pixels."""
    width, height = 255, 4120  # more rows than one block of (1 << 20) // 255; each row starts at another value
    values = (np.arange(width * height) % 256 - 128).reshape(height, width)
    data = values.astype(dtype).ravel()
    expected = np.where((values >= 0) & (values <= 25), 254, np.where(values >= 65, 0, 205)).astype(np.uint8)[::-1]
    np.testing.assert_array_equal(mapio.occupancy_to_pgm_pixels(data, width, height), expected)
    pgm, _ = mapio.map_file_contents("/tmp/m", data, width, height, 0.05, 0.0, 0.0)
    header = b"P5\n# CREATOR: map_saver.cpp 0.050 m/pix\n255 4120\n255\n"
    assert bytes(pgm) == header + expected.tobytes()
