"""docs/guide/importing.md's console blocks run, in order, on files written as the
study's logger writes them; its reproduce block is the test that 'handtool
reproduce --data' runs on imported data. (Its Python blocks run in test_docs.py,
with every page's.)"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from handtool.cli import main
from import_helpers import Plan, StudyMotion, write_study_bag, write_study_csv

PAGE = Path(__file__).resolve().parents[1] / "docs" / "guide" / "importing.md"


def console_blocks(text: str) -> list[str]:
    return re.findall(r"```console\n(.*?)```", text, flags=re.DOTALL)


def test_bringing_your_recordings_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    write_study_csv(tmp_path / "2017-10-04_14-05.csv", StudyMotion(0), Plan())
    for k in range(3):
        write_study_csv(
            tmp_path / f"2017-10-05_10-0{k}.csv",
            StudyMotion(seed=k + 1),
            Plan(duration=6.0),
        )
    write_study_bag(tmp_path / "run.bag", StudyMotion(0), Plan())
    found = console_blocks(PAGE.read_text())
    assert len(found) >= 2
    for code in found:
        for line in code.splitlines():
            if line.startswith("$ handtool "):
                argv = shlex.split(line[len("$ handtool ") :])
                assert main(argv) == 0, line
    out = capsys.readouterr()
    assert "repeated (stale)" in out.err
    assert "## 2. Table 1" in (tmp_path / "report" / "report.md").read_text()
    assert len(list((tmp_path / "sessions").glob("*.mcap"))) == 2
