"""The README documents every parameter, topic and service the node has (tables generated from the code)."""

import re

from conftest import REPO
from ekf_rgbd_slam.config_doc import markdown_tables, walk
from ekf_rgbd_slam.config import SlamConfig

README = (REPO / "README.md").read_text()
NODE = (REPO / "src/ekf_rgbd_slam/src/ekf_rgbd_slam/node.py").read_text()


def test_parameter_tables_are_current():
    assert markdown_tables() in README, "run scripts/update_readme.py"


def test_every_parameter_is_documented():
    for key, _, _, comment in walk(SlamConfig):
        assert "`~%s`" % key in README
        assert comment, "parameter %s has no comment to document it" % key


def test_every_topic_and_service_is_documented():
    names = re.findall(r'rospy\.(?:Publisher|Subscriber|Service)\("([^"]+)"', NODE)
    names += re.findall(r'message_filters\.Subscriber\("([^"]+)"', NODE)
    assert len(names) >= 12
    for name in names:
        assert "`%s`" % name in README or "`%s` and" % name in README, name
