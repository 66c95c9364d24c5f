"""Every `dmarl` command line the documents show parses as the command line does (each subcommand and flag
exists and every value is of its kind), every script they name exists, and the README stays a manual."""

import re
import shlex
from pathlib import Path

import pytest

from dmarl_tools.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", ROOT / "models" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PLACEHOLDER = re.compile(r"\[|\||…|\.\.\.|<|\b[A-Z][A-Z_]*\b")  # a synopsis, not a command line


def command_lines(path: Path) -> list[str]:
    """The `dmarl ...` command lines of a document: in fenced blocks (continuations joined, comments cut) and in
    inline code."""
    text = path.read_text()
    found = []
    for block in re.findall(r"```(?:bash)?\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("  #")[0].strip()
            found.append(line)
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    found += [m.replace("\n", " ") for m in re.findall(r"`([^`]+)`", prose)]
    commands = []
    for line in found:
        line = re.sub(r"^(sudo |RAY_\w+=\S+ )+", "", line.strip())
        if re.match(r"(\.venv/bin/)?dmarl ", line) and not PLACEHOLDER.search(line.split(" ", 1)[1]):
            commands.append(line)
    return commands


ALL = [(path.relative_to(ROOT).as_posix(), line) for path in DOCUMENTS for line in command_lines(path)]


def test_the_documents_show_commands():
    assert len(ALL) > 30
    readme = [line for where, line in ALL if where == "README.md"]
    assert any(line.startswith(".venv/bin/dmarl train --recipe") for line in readme)


@pytest.mark.parametrize("where,line", ALL, ids=[f"{w}:{i}" for i, (w, _l) in enumerate(ALL)])
def test_a_documented_command_line_parses(where, line, capsys):
    """A whole command line parses; a name in prose (`dmarl launch`) names a subcommand that exists."""
    args = shlex.split(line)[1:]
    try:
        build_parser().parse_args(args)
    except SystemExit as exc:
        err = capsys.readouterr().err
        reference = "the following arguments are required" in err and len(args) <= 2
        assert exc.code == 0 or reference, f"{where}: `{line}` does not parse: {err[-300:]}"


def test_the_scripts_the_documents_name_exist():
    for path in DOCUMENTS:
        for script in re.findall(r"\b(scripts/[\w.]+\.(?:sh|py))", path.read_text()):
            assert (ROOT / script).is_file(), f"{path.name} names {script}"


def test_the_readme_is_a_manual_of_at_most_250_lines_without_dates_or_issue_numbers():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 250
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b|[Ii]ssue \d+|\btoday\b", readme)
    for section in ("## Two commands", "## Train", "## Evaluate", "## Deploy", "## Parameters", "## Results"):
        assert section in readme
