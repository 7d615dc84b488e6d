"""experiments/suite_record.py: the test-suite record is parsed from the run's own log, times and load samples."""
import json

import pytest

from experiments import suite_record

LOG = """bringing up nodes...
........ [100%]
-- Docs: https://docs.pytest.org/en/stable/how-to/capture-warnings.html
438 passed, 36 skipped, 94 warnings in 984.45s (0:16:24)

real	17m29.874s
user	30m53.123s
"""


def test_record_from_log_times_and_load(tmp_path):
    (tmp_path / "log").write_text(LOG)
    (tmp_path / "t.txt").write_text("1.0 2.5 tests/test_a.py::test_x\n0.5 0.5 tests/test_a.py::test_y[1]\n"
                                    "3.0 4.0 tests/test_b.py::test_z\n")
    (tmp_path / "load").write_text("3.10 2.0 1.0 1/2 3\n4.45 2.0 1.0 1/2 3\n2.05 2.0 1.0 1/2 3\n")
    out = tmp_path / "suite.json"
    args = ["--label", "idle", "--log", str(tmp_path / "log"), "--times", str(tmp_path / "t.txt"),
            "--load", str(tmp_path / "load"), "--commit", "abc", "--out", str(out)]
    assert suite_record.main(args) == 0
    assert suite_record.main(args) == 0  # the same label again: replaced, not appended
    (run,) = json.loads(out.read_text())["runs"]
    assert run["counts"] == {"passed": 438, "skipped": 36, "warnings": 94}
    assert (run["pytest_s"], run["total_s"], run["load_1min"]) == (984.45, 1049.9, [2.05, 4.45])
    assert run["per_file_s"] == {"tests/test_b.py": 4.0, "tests/test_a.py": 3.0}
    assert run["slowest"][0] == {"test": "tests/test_b.py::test_z", "s": 4.0} and run["test_seconds_sum"] == 7.0


def test_a_log_without_a_summary_is_one_line(tmp_path, capsys):
    (tmp_path / "log").write_text("Traceback ...\n")
    with pytest.raises(SystemExit) as e:
        suite_record.main(["--label", "x", "--log", str(tmp_path / "log"), "--commit", "abc",
                           "--out", str(tmp_path / "s.json")])
    assert e.value.code == 2 and "no pytest summary line" in capsys.readouterr().err
    assert not (tmp_path / "s.json").exists()
