"""docs/usage.md's walkthrough, run as written (the scenario cut to its first 8 frames)."""

import re
import shlex
from pathlib import Path

from reefmap.cli import main

USAGE = Path(__file__).resolve().parents[2] / "docs" / "usage.md"


def _walkthrough_blocks():
    text = USAGE.read_text()
    section = text.split("<!-- walkthrough:start -->")[1].split("<!-- walkthrough:end -->")[0]
    bash = re.findall(r"```bash\n(.*?)```", section, re.S)
    python = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(bash) == 1 and len(python) == 1
    return [line for line in bash[0].splitlines() if line.strip()], python[0]


def test_walkthrough_runs_as_documented(tmp_path, monkeypatch, capsys):
    commands, snippet = _walkthrough_blocks()
    monkeypatch.chdir(tmp_path)
    assert [shlex.split(c)[:2] for c in commands] == [
        ["reefmap", "simulate"],
        ["reefmap", "export-bag"],
        ["reefmap", "map"],
        ["reefmap", "map"],
    ]
    for command in commands:
        args = shlex.split(command)[1:]
        if args[:2] == ["simulate", "scenario"]:
            args += ["--frames", "8"]
        if args[0] in ("simulate", "map"):
            args += ["--no-progress"]
        assert main(args) == 0, command
    exec(compile(snippet, str(USAGE), "exec"), {})
    assert "same map" in capsys.readouterr().out
