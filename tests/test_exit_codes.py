"""One exit-code table for every node and the `dmarl` command, each code with one meaning, listed in the README."""

from pathlib import Path

from dmarl_msgs_py.exit_codes import ExitCode

ROOT = Path(__file__).resolve().parents[1]


def test_no_code_means_two_things():
    assert len(ExitCode.__members__) == len(set(ExitCode))  # an IntEnum makes a repeated value an alias


def test_the_readme_lists_every_code():
    readme = (ROOT / "README.md").read_text()
    for code in ExitCode:
        assert f"| {code.value} | `{code.name}` |" in readme, code


def test_a_node_leaves_with_its_code_even_while_a_c_call_holds_the_gil():
    # what close_and_exit relies on when Fast DDS blocks in a teardown: neither a thread's timeout nor a signal
    # handler runs then; the timer's _exit does, with the node's code
    import subprocess
    import sys
    import time

    script = ("import re\nfrom dmarl_msgs_py.ros import exit_at_deadline\n"
              "assert exit_at_deadline(0.5, 6)\n"
              "re.match(r'(a+)+b', 'a' * 60)\n")  # hours of backtracking in C, the GIL held throughout
    start = time.monotonic()
    done = subprocess.run([sys.executable, "-c", script], timeout=30)
    assert done.returncode == int(ExitCode.DISTURBED) == 6
    assert time.monotonic() - start < 10
