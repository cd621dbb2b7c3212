"""Memory bounds outside the keyframe store: the result plot reduces a large grid before matplotlib sees it."""

import numpy as np

from ekf_rgbd_slam.outputs import plot_image


def test_the_plot_image_is_reduced_keeping_occupied_then_free_cells():
    cells = np.full((5, 7), -1, dtype=np.int8)
    cells[0, 0] = 100
    cells[1, 1] = 0
    cells[4, 6] = 0
    small = plot_image(cells, max_cells=3)  # factor 3: 2 x 3 blocks
    assert small.shape == (2, 3) and small.dtype == np.float32
    np.testing.assert_allclose(
        small, [[0.0, 0.8, 0.8], [0.8, 0.8, 1.0]], rtol=1e-6
    )  # occupied wins over free in a block
    full = plot_image(cells)  # small grids are plotted cell for cell
    assert full.shape == cells.shape
    assert full[0, 0] == 0.0 and full[1, 1] == 1.0 and full[2, 2] == np.float32(0.8)


def test_a_campus_size_grid_plots_at_most_2048_cells_a_side():
    cells = np.full((3900, 4000), -1, dtype=np.int8)  # 15.6 M cells, like the campus route's published grid
    cells[1234, 2345] = 100
    image = plot_image(cells)
    assert max(image.shape) <= 2048 and image.nbytes <= 2048 * 2048 * 4
    assert (image == 0.0).sum() == 1  # a single wall cell survives the reduction
