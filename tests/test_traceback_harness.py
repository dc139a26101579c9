"""The harness of tests/conftest.py fails a test whose processes printed a Python traceback,
however the test started them and wherever their output went: an inner pytest run (a child
process, with this suite's conftest) on a few tiny tests, each starting a child that raises
or one that does not."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent

INNER = """
import subprocess
import sys

import pytest

RAISE = "import sys; sys.stderr.write('before\\\\n'); 1 / 0"
PY = sys.executable


@pytest.fixture(scope="module")
def started_by_a_module_fixture(tmp_path_factory):
    log = tmp_path_factory.mktemp("fixture") / "child.log"
    with log.open("w") as f:
        subprocess.run([PY, "-c", RAISE], stderr=f)


def test_inherited_stderr():
    subprocess.run([PY, "-c", RAISE])


def test_piped_stderr_is_still_the_tests_to_read():
    result = subprocess.run([PY, "-c", RAISE], capture_output=True, text=True)
    assert result.stderr.startswith("before\\n") and "ZeroDivisionError" in result.stderr


def test_read_line_by_line_from_popen():
    proc = subprocess.Popen([PY, "-c", RAISE], stderr=subprocess.PIPE, text=True)
    assert next(iter(proc.stderr)) == "before\\n"
    proc.communicate()


def test_merged_into_stdout():
    out = subprocess.run([PY, "-c", RAISE], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    assert b"ZeroDivisionError" in out.stdout


def test_thrown_away():
    subprocess.run([PY, "-c", RAISE], stderr=subprocess.DEVNULL)


def test_a_grandchild():
    subprocess.run([PY, "-c", f"import subprocess; subprocess.run([{PY!r}, '-c', {RAISE!r}])"])


def test_a_log_file_in_tmp_path(tmp_path):
    with (tmp_path / "sitl-1.log").open("w") as f:
        subprocess.run([PY, "-c", RAISE], stdout=f, stderr=subprocess.STDOUT)


def test_a_log_the_child_writes_itself(tmp_path):
    code = ("import logging, sys; logging.basicConfig(filename=sys.argv[1])\\n"
            "try:\\n 1 / 0\\nexcept ZeroDivisionError:\\n logging.exception('oops')")
    (tmp_path / "out").mkdir()
    subprocess.run([PY, "-c", code, str(tmp_path / "out" / "events.log")], check=True)


def test_a_module_fixture(started_by_a_module_fixture):
    pass


def test_a_clean_child(tmp_path):
    out = subprocess.run([PY, "-c", "print('fine')"], capture_output=True, text=True)
    assert out.stdout == "fine\\n"
    (tmp_path / "note.txt").write_text("no trace here")


@pytest.mark.allow_traceback(reason="makes its child raise on purpose")
def test_opted_out():
    subprocess.run([PY, "-c", RAISE])
"""

CAUGHT = [
    "test_inherited_stderr",
    "test_piped_stderr_is_still_the_tests_to_read",
    "test_read_line_by_line_from_popen",
    "test_merged_into_stdout",
    "test_thrown_away",
    "test_a_grandchild",
    "test_a_log_file_in_tmp_path",
    "test_a_log_the_child_writes_itself",
    "test_a_module_fixture",
]


@pytest.mark.allow_traceback(reason="its inner pytest run reports the tracebacks it caught")
def test_the_harness_fails_every_test_whose_child_printed_a_traceback(tmp_path):
    inner = tmp_path / "inner"
    inner.mkdir()
    (inner / "conftest.py").write_text((HERE / "conftest.py").read_text())
    (inner / "test_inner.py").write_text(INNER)
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:xdist", "-p", "no:cacheprovider", "-rA",
         "-q", "--basetemp", str(tmp_path / "basetemp"), "test_inner.py"],
        cwd=inner, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    out = result.stdout
    outcomes = {name: [] for name in [*CAUGHT, "test_a_clean_child", "test_opted_out"]}
    for kind, name in re.findall(r"^(PASSED|FAILED|ERROR) test_inner\.py::(\w+)", out, re.M):
        outcomes[name].append(kind)
    for name in CAUGHT:  # each test body passed; its teardown failed on the traceback
        assert outcomes[name] == ["PASSED", "ERROR"], (name, out[-4000:])
    assert outcomes["test_a_clean_child"] == ["PASSED"], out[-4000:]
    assert outcomes["test_opted_out"] == ["PASSED"], out[-4000:]
    # the failure names the file and shows the traceback down to the exception, once per
    # test in the errors' section (the short summary repeats it as far as the terminal is wide)
    errors = out.split("short test summary info")[0]
    assert errors.count("a process of this test printed a Python traceback") == len(CAUGHT)
    assert re.search(
        r"--- \S+/fixture0/child\.log:\n +Traceback \(most recent call last\):"
        r"\n(?: .*\n)+ +ZeroDivisionError: division by zero",
        out,
    ), out[-4000:]
    assert re.search(r"--- \S+/out/events\.log:\n +Traceback", out), out[-4000:]
    assert result.returncode == 1
