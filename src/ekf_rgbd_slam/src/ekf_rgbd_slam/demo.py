"""Placeholder demo: extract lines from a built-in synthetic scan of a room corner and print them."""
import math

import numpy as np

from slam_core import LineExtractor


def synthetic_corner_scan(num_beams=640, fov=math.radians(58.0)):
    """A Kinect-like scan of two walls (x = 3 m and y = 1.2 m) meeting in a corner."""
    angle_min = -fov / 2
    increment = fov / (num_beams - 1)
    angles = angle_min + increment * np.arange(num_beams)
    with np.errstate(divide="ignore"):
        r_front = np.where(np.cos(angles) > 0, 3.0 / np.cos(angles), np.inf)
        r_side = np.where(np.sin(angles) > 0, 1.2 / np.sin(angles), np.inf)
    return np.minimum(r_front, r_side), angle_min, increment


def main():
    ranges, angle_min, increment = synthetic_corner_scan()
    lines = LineExtractor().extract(ranges, angle_min, increment, 0.45, 10.0)
    print("%d lines from a synthetic %d-beam scan:" % (len(lines), ranges.size))
    for i in range(len(lines)):
        print("  rho = %.3f m  alpha = %7.2f deg  points = %3d" % (
            lines.rho[i], math.degrees(lines.alpha[i]), lines.num_points[i]))


if __name__ == "__main__":
    main()
