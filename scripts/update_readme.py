#!/usr/bin/env python3
"""Regenerate the README's parameter tables from the config tree (run under `source scripts/env.sh`)."""
import pathlib
import re
import sys

from ekf_rgbd_slam.config_doc import markdown_tables

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def main():
    text = README.read_text()
    new = re.sub(r"(<!-- BEGIN PARAMETER TABLES \(generated\) -->\n).*?(<!-- END PARAMETER TABLES -->)",
                 lambda m: m.group(1) + markdown_tables() + "\n" + m.group(2), text, flags=re.S)
    if new != text:
        README.write_text(new)
        print("README.md: parameter tables updated")
    return 0


if __name__ == "__main__":
    sys.exit(main())
