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
