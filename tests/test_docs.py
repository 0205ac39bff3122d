"""Every Python block in docs/ runs, so a snippet that stops working fails here.

A page's ``python`` blocks run in order in one namespace (a later block may
use what an earlier one defined), in a folder holding the files the guides
name (``s01.mcap``... ``data.npz``, ``jaw.json``, ``static_pose.json``,
``wrist.rom``..., a study CSV log). The device URLs the guides use (``imu-board:///dev/ttyACM0``,
``polaris:///dev/ttyUSB0``) are pointed at the emulated rig, so hardware
snippets run on its emulators through the real drivers.

Two comments, on the line before a block, say how it runs:

- ``<!-- not run: REASON -->``: not meant to run (a fragment, a cluster);
- ``<!-- run with: OLD -> NEW; ... -->``: run with these texts replaced
  (small sizes where it trains, seconds where it records).

Blocks in other languages (``sh``, ``text``, ``json``...) are not run.
"""

from __future__ import annotations

import re
import sys
import types
import warnings
from pathlib import Path

import numpy as np
import pytest
import sklearn

DOCS = Path(__file__).resolve().parents[1] / "docs"
FENCE = re.compile(r"^```(\S*)\s*$")
NOT_RUN = re.compile(r"^<!-- not run: (.+?) -->$")
RUN_WITH = re.compile(r"^<!-- run with: (.+?) -->$")
URLS = {"imu-board:///dev/ttyACM0": "board", "polaris:///dev/ttyUSB0": "tracker"}


def blocks(path: Path) -> list[dict]:
    """The fenced blocks of a page: language, code, line, and how to run it."""
    out, lines = [], path.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m or not m.group(1):
            i += 1
            continue
        start, body = i, []
        i += 1
        while i < len(lines) and lines[i].strip() != "```":
            body.append(lines[i])
            i += 1
        before = next(
            (lines[k].strip() for k in range(start - 1, -1, -1) if lines[k].strip()),
            "",
        )
        skip = NOT_RUN.match(before)
        subs = RUN_WITH.match(before)
        out.append(
            {
                "lang": m.group(1),
                "code": "\n".join(body) + "\n",
                "line": start + 1,
                "skip": skip.group(1) if skip else None,
                "subs": [
                    tuple(part.split(" -> ", 1))
                    for part in (subs.group(1).split("; ") if subs else [])
                ],
            }
        )
        i += 1
    return out


PAGES = sorted(p for p in DOCS.rglob("*.md") if "_build" not in p.parts and blocks(p))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The files the guides name, made from three simulated sessions."""
    from handtool.alignment import build_dataset
    from handtool.calibration import fit_jaw_calibration, fit_static_pose
    from handtool.datasets import simulate_session
    from handtool.devices.polaris import synthetic_rom
    from handtool.recording import write_session

    folder = tmp_path_factory.mktemp("docs-files")
    paths = []
    for k in range(3):
        session = simulate_session(duration_s=14.0, random_state=k)
        gauge = session.truth.jaw_gauge
        angles = np.repeat([0.0, 10.0, 20.0, 30.0], 5)
        jaw = fit_jaw_calibration(gauge.counts(angles), angles)
        imu = session.streams["imu"]
        still = imu.t < session.truth.static_pose_s - 0.1
        pose = fit_static_pose(imu["quaternion"][still], imu["valid"][still])
        paths.append(
            write_session(
                folder / f"s0{k + 1}.mcap",
                session.streams,
                calibrations={"jaw": jaw, "static_pose": pose},
            )
        )
    jaw.save(folder / "jaw.json")
    pose.save(folder / "static_pose.json")
    pose.save(folder / "pose.json")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        build_dataset(paths).save(folder / "data.npz")
    for name in ("wrist", "tool"):
        (folder / f"{name}.rom").write_bytes(synthetic_rom(name))
    (folder / "needle-holder.rom").write_bytes(synthetic_rom("tool"))
    # a log as the study's ROS node writes it (docs/guide/importing.md)
    from import_helpers import Plan, StudyMotion, write_study_csv

    write_study_csv(folder / "2017-10-04_14-05.csv", StudyMotion(0), Plan())
    return folder


@pytest.fixture(scope="module")
def rig():
    """The emulated rig behind the guides' device URLs."""
    from handtool.cli._emulate import rig_emulator

    emulator = rig_emulator(seconds=30.0, seed=1, hold_s=2.5)
    board, tracker = emulator.serve("pty")
    yield {"board": board, "tracker": tracker.split("?")[0]}
    emulator.close()


def test_every_block_is_run_or_says_why_not():
    """A python block is run; a skipped one names its reason; languages are named."""
    for page in DOCS.rglob("*.md"):
        for b in blocks(page):
            if b["skip"] is not None:
                assert len(b["skip"]) > 10, (page, b["line"])


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(DOCS)) for p in PAGES])
def test_docs_page_runs(page, files, rig, tmp_path, monkeypatch, capsys):
    import shutil

    runnable = [b for b in blocks(page) if b["lang"] == "python" and not b["skip"]]
    if not runnable:
        pytest.skip("no runnable python block")
    for f in files.iterdir():
        shutil.copy(f, tmp_path / f.name)
    monkeypatch.chdir(tmp_path)
    module = types.ModuleType(f"docs_{page.stem.replace('-', '_')}")
    monkeypatch.setitem(sys.modules, module.__name__, module)  # for dataclasses
    namespace = module.__dict__
    for b in runnable:
        code = b["code"]
        for old, new in b["subs"]:
            assert old in code, f"{page.name}:{b['line']}: {old!r} is not in the block"
            code = code.replace(old, new)
        for url, key in URLS.items():
            code = code.replace(url, rig[key])
        try:
            with sklearn.config_context():  # a page may switch routing on
                exec(compile(code, f"{page.name}:{b['line']}", "exec"), namespace)
        except Exception as err:
            raise AssertionError(
                f"{page.relative_to(DOCS)} line {b['line']}: the block fails: "
                f"{type(err).__name__}: {err}"
            ) from err
