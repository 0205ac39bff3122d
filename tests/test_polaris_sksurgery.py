"""External fidelity: scikit-surgerynditracker (ndicapi, C) tracks our emulator.

The emulator runs in its own process (``handtool emulate polaris``),
as a real device would: ndicapi holds the GIL through its blocking serial
calls, so an emulator thread in the test process would starve.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from handtool.devices.polaris import synthetic_rom

nditracker = pytest.importorskip("sksurgerynditracker.nditracker")

WRIST = ([0.5, 0.5, -0.5, 0.5], [10.0, -20.0, -1000.0])
TOOL = ([0.9238795, 0.0, 0.3826834, 0.0], [42.5, 7.25, -912.0])


@pytest.fixture
def setup(tmp_path):
    """ROM files for wrist, tool and probe; a poses file where probe is occluded."""
    roms = []
    for name in ("wrist", "tool", "probe"):
        path = tmp_path / f"{name}.rom"
        path.write_bytes(synthetic_rom(name))
        roms.append(str(path))
    poses = tmp_path / "poses.npz"
    arrays = {"host_ns": np.array([0])}
    for name, (q, p) in {
        "wrist": WRIST,
        "tool": TOOL,
        "probe": ([np.nan] * 4, [np.nan] * 3),
    }.items():
        arrays[f"{name}/quaternion"] = np.array([q])
        arrays[f"{name}/translation"] = np.array([p])
        arrays[f"{name}/error"] = np.array([0.125])
    np.savez(poses, **arrays)
    return roms, str(poses)


def start_emulator(*args):
    proc = subprocess.Popen(
        [sys.executable, "-m", "handtool.cli", "emulate", "polaris", *args],
        stdout=subprocess.PIPE,
        text=True,
    )
    address = proc.stdout.readline().strip()
    assert address, "the emulator printed no address"
    return proc, address


def check_tracking(tracker, *, atol):
    tracker.start_tracking()
    try:
        handles, _, frames, tracking, quality = tracker.get_frame()
        _, _, later, _, _ = tracker.get_frame()
    finally:
        tracker.stop_tracking()
        tracker.close()
    assert handles == [0x0A, 0x0B, 0x0C]
    wrist, tool, probe = (np.asarray(t).ravel() for t in tracking)
    np.testing.assert_allclose(wrist[:4], WRIST[0], atol=atol)
    np.testing.assert_allclose(wrist[4:], WRIST[1], atol=100 * atol)
    np.testing.assert_allclose(tool[:4], TOOL[0], atol=atol)
    np.testing.assert_allclose(tool[4:], TOOL[1], atol=100 * atol)
    assert np.isnan(probe).all()  # MISSING
    assert quality[0] == pytest.approx(0.125, abs=atol) and np.isnan(quality[2])
    assert later[0] >= frames[0]


def test_sksurgery_tracks_the_emulator_over_a_pty(setup):
    roms, poses = setup
    proc, path = start_emulator("--pty", "--poses", poses)
    try:
        tracker = nditracker.NDITracker(
            {
                "tracker type": "polaris",
                "serial port": path,
                "romfiles": roms,
                "use quaternions": True,
            }
        )
        assert tracker._get_firmware_version().strip() == "Polaris Spectra Rev 010"
        assert tracker._capture_string == "BX:0801"
        check_tracking(tracker, atol=1e-6)
    finally:
        proc.terminate()
        assert proc.wait(5) == 0


def test_sksurgery_tracks_the_emulator_as_a_vega_over_tcp(setup, tmp_path, monkeypatch):
    roms, poses = setup
    # sksurgerynditracker pings the host before connecting; this machine may
    # have no ping (or no raw-socket rights): stand in for it, ICMP is not
    # what this test is about.
    shim = tmp_path / "bin"
    shim.mkdir()
    (shim / "ping").write_text("#!/bin/sh\nexit 0\n")
    (shim / "ping").chmod(0o755)
    monkeypatch.setenv("PATH", f"{shim}{os.pathsep}{os.environ['PATH']}")
    proc, address = start_emulator(
        "--tcp", "0", "--poses", poses, "--firmware", "Polaris Vega 008"
    )
    host, port = address.rsplit(":", 1)
    assert host == "127.0.0.1"
    try:
        tracker = nditracker.NDITracker(
            {
                "tracker type": "vega",
                "ip address": host,
                "port": int(port),
                "romfiles": roms,
                "use quaternions": True,
            }
        )
        assert tracker._capture_string == "TX:0801"  # Vega 008 misreports BX
        check_tracking(tracker, atol=1e-4)  # TX text has 1e-4 resolution
    finally:
        proc.terminate()
        assert proc.wait(5) == 0
