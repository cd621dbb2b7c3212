"""The fuzz suite inside `make test`: >= 10 000 seeded inputs over the core's Python API and the CARMEN and bag
readers, each family in its own subprocess (tests/fuzz_hostile.py; `make fuzz` runs 10^6)."""

import json
import subprocess
import sys

import fuzz_hostile
from conftest import REPO


def test_ten_thousand_fuzzed_inputs_no_crash_hang_or_violation(tmp_path):
    report_path = tmp_path / "fuzz.json"
    proc = subprocess.run(
        [
            sys.executable,
            str(REPO / "tests" / "fuzz_hostile.py"),
            "--inputs",
            "10000",
            "--seed",
            "15",
            "--json",
            str(report_path),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    report = json.loads(report_path.read_text())
    assert report["total"]["inputs"] >= 10000, proc.stdout
    assert report["total"] == dict(report["total"], crashes=0, hangs=0, violations=0, unexpected=0), proc.stdout
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for family, counts in report["families"].items():
        # Both sides of every family are exercised: accepted inputs (whose state is checked) and refusals.
        assert counts["accepted"] > 0.1 * counts["inputs"] and counts["refused"] > 0.1 * counts["inputs"], family


def test_huge_declared_sizes_in_a_bag_are_refused_or_read_without_a_hang(tmp_path):
    """Every record length, count and chunk size of a small bag, and the words of its first messages (array and
    string lengths), set to 10^8 .. 2^32 - 1 in turn: each read ends refused (BagError) or accepted with well-formed
    events, within the fuzzer's hang limit of CPU time (no read sized by a declared length)."""
    cases, cpu, _wall, problems = fuzz_hostile.probe_declared_lengths(str(tmp_path))
    assert cases > 500 and problems == []
    assert cpu < fuzz_hostile.PER_INPUT_LIMIT, cpu
