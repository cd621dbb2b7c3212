"""Documentation of the config tree, generated from the dataclasses themselves (their field comments).

    python3 -m ekf_rgbd_slam.config_doc table     # the README's parameter tables (Markdown)
    python3 -m ekf_rgbd_slam.config_doc yaml      # a complete YAML of the defaults, with comments

Tests check that the README holds every parameter, so the tables cannot drift from the code.
"""

import dataclasses
import inspect
import re
import sys
import typing

from ekf_rgbd_slam.config import GMAPPING_IGNORED, GridParams, SlamConfig
from slam_core.grid import GridConfig

_FIELD_LINE = re.compile(r"^\s*(\w+)\s*:\s*[^=]+=\s*.*?#\s*(.*)$")


def field_comments(cls):
    """{field name: its trailing comment} read from the class source (make_dataclass classes: their origin's)."""
    source_cls = GridConfig if cls is GridParams else cls
    comments = {}
    for line in inspect.getsource(source_cls).splitlines():
        match = _FIELD_LINE.match(line)
        if match:
            comments[match.group(1)] = match.group(2).strip()
    return comments


def walk(cls, prefix=""):
    """(dotted key, type name, default, comment) for every leaf parameter of dataclass `cls`."""
    hints = typing.get_type_hints(cls)
    comments = field_comments(cls)
    instance = cls()
    for f in dataclasses.fields(cls):
        value = getattr(instance, f.name)
        key = prefix + f.name
        if dataclasses.is_dataclass(value):
            for row in walk(type(value), key + "/"):
                yield row
        else:
            yield key, getattr(hints[f.name], "__name__", str(hints[f.name])), value, comments.get(f.name, "")


def _format(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(round(value, 10))
    if isinstance(value, str):
        return value if value else "''"
    return repr(value)


def markdown_tables():
    rows = list(walk(SlamConfig))
    out = []
    groups = [("", "Top level: GMapping's names, and `mode`")] + [
        (f.name + "/", "`%s/`" % f.name) for f in dataclasses.fields(SlamConfig) if dataclasses.is_dataclass(f.default)
    ]
    for prefix, title in groups:
        out.append("#### %s\n" % title)
        out.append("| parameter | type | default | meaning |")
        out.append("|---|---|---|---|")
        for key, type_name, value, comment in rows:
            inside = key.startswith(prefix) and "/" not in key[len(prefix) :]
            if inside:
                out.append("| `~%s` | %s | `%s` | %s |" % (key, type_name, _format(value), comment.replace("|", "\\|")))
        out.append("")
    out.append(
        "Accepted and ignored (no meaning for an EKF over lines): %s." % ", ".join("`%s`" % k for k in GMAPPING_IGNORED)
    )
    return "\n".join(out)


def commented_yaml(cls=SlamConfig, indent=0):
    lines = []
    comments = field_comments(cls)
    instance = cls()
    for f in dataclasses.fields(cls):
        value = getattr(instance, f.name)
        pad = "  " * indent
        if dataclasses.is_dataclass(value):
            lines.append("%s%s:" % (pad, f.name))
            lines.extend(commented_yaml(type(value), indent + 1))
        else:
            comment = comments.get(f.name, "")
            lines.append(("%s%s: %s" % (pad, f.name, _format(value))) + ("  # " + comment if comment else ""))
    return lines


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    what = argv[0] if argv else "table"
    if what == "table":
        print(markdown_tables())
    elif what == "yaml":
        print("\n".join(commented_yaml()))
    else:
        print("usage: python3 -m ekf_rgbd_slam.config_doc [table|yaml]", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
