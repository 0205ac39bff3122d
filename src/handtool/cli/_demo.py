"""``handtool demo``: record, align, train and report, end to end, without hardware.

The emulators play simulated surgeons on a real byte stream; the production
drivers, the Recorder and the alignment turn them into a data set exactly as
they would real sessions. Real-time recording is slow, so the recorded
sessions are short and run side by side; the simulator's quick path adds
longer sessions for training, and the held-out test sessions are recorded
ones. The output says what came from where.
"""

from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ._common import (
    add_command,
    at_least,
    make_device,
    operator_prompt,
    positive,
    progress,
    save_model,
    status,
)

EXAMPLE = """\
handtool demo                         # about 3-5 minutes on a two-core laptop
handtool demo --quick                 # under a minute: tiny sessions and models
handtool demo --board imu-board:///dev/ttyACM0 --tracker polaris:///dev/ttyUSB0 \\
    --tools wrist=wrist.rom,tool=tool.rom --sessions 4 --seconds 120
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "demo",
        help="record simulated surgeons through the real stack, train, print Table 1",
        description=(
            "The whole workflow in one command. Without hardware: simulate surgeons, "
            "calibrate the jaw gauge and capture each session's static pose through "
            "the emulated glove board, record short sessions through the emulators, "
            "the real drivers and the Recorder (side by side, in real time), align "
            "them, add longer sessions from the simulator's quick path for training, "
            "train and sweep a DFNN and an LSTM, evaluate every model on held-out "
            "recorded sessions, print the study's Table 1 and write the study report. "
            "With --board and --tracker it records real devices instead (you are asked "
            "to set the jaw, hold the static pose and start each session)."
        ),
        example=EXAMPLE,
    )
    p.add_argument(
        "--sessions", type=int, help="sessions to record (default 3; --quick 2)"
    )
    p.add_argument(
        "--seconds",
        type=float,
        help="seconds per recorded session (default 25; --quick 4)",
    )
    p.add_argument(
        "--sim-sessions",
        type=int,
        help="extra simulated training sessions (default 5; --quick 3)",
    )
    p.add_argument(
        "--sim-seconds",
        type=float,
        help="seconds per simulated session (default 56; --quick 12)",
    )
    p.add_argument(
        "-o",
        "--output",
        default="out/demo",
        help="folder for the recordings, models and report (default out/demo/)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace what an earlier demo wrote in the -o folder",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="tiny sessions and models: a smoke test of the whole stack",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--transport",
        default="pyserial",
        choices=("pyserial", "pty", "tcp"),
        help="the emulators' byte stream (default pyserial)",
    )
    p.add_argument(
        "--n-jobs", type=int, help="parallel fits in the sweep (-1: every core)"
    )
    p.add_argument("--board", metavar="URL", help="a real glove board (with --tracker)")
    p.add_argument("--tracker", metavar="URL", help="a real tracker (with --board)")
    p.add_argument("--tools", help="with --tracker: wrist=wrist.rom,tool=tool.rom")
    p.set_defaults(func=run)


def _sizes(args: argparse.Namespace) -> dict[str, Any]:
    quick = args.quick

    def given(
        value: Any, default: Any
    ) -> Any:  # an explicit 0 is checked, not replaced
        return default if value is None else value

    sizes = {
        "sessions": given(args.sessions, 2 if quick else 3),
        "seconds": given(args.seconds, 4.0 if quick else 25.0),
        "sim_sessions": given(args.sim_sessions, 3 if quick else 5),
        "sim_seconds": given(args.sim_seconds, 12.0 if quick else 56.0),
    }
    at_least("--sessions", sizes["sessions"], 1, "record at least one session")
    at_least("--seconds", sizes["seconds"], 2, "record sessions of at least 2 s")
    at_least("--sim-sessions", sizes["sim_sessions"], 0)
    positive("--sim-seconds", sizes["sim_seconds"], "seconds")
    return sizes


def _refuse_a_used_folder(out: Path, overwrite: bool) -> None:
    """The demo rewrites its folder: one that holds anything needs ``--overwrite``."""
    if out.exists() and not out.is_dir():
        raise FileExistsError(
            f"-o {str(out)!r} is a file; the demo writes a folder (recordings, "
            "models, report): choose a folder name."
        )
    if not overwrite and out.is_dir() and any(out.iterdir()):
        raise FileExistsError(
            f"-o {str(out)!r} is not empty (an earlier demo?); pass --overwrite to "
            "replace what the demo writes there, or choose another folder with -o."
        )


# ------------------------------------------------------------- recording
def _record_simulated(
    args: argparse.Namespace,
    sizes: dict[str, Any],
    rec_dir: Path,
    pool: list[Any],
    jaw: Any,
) -> list[Path]:
    """Record every session at once: one emulated rig and Recorder each."""
    from ..calibration import capture_static_pose
    from ..datasets import simulate_session
    from ..recording import Recorder
    from ._rig import EmulatedRig, instrument_gauge

    gauge = instrument_gauge(args.seed)
    seconds = sizes["seconds"]
    paths = [
        rec_dir / f"rec{k + 1}-{pool[k % len(pool)].name}.mcap"
        for k in range(sizes["sessions"])
    ]
    results: dict[int, Any] = {}
    errors: list[BaseException] = []

    def one(k: int) -> None:
        try:
            session = simulate_session(
                surgeon=pool[k % len(pool)],
                duration_s=seconds + 5.0,
                static_pose_s=2.5,
                jaw_gauge=gauge,
                random_state=np.random.default_rng([args.seed, 100 + k]),
            )
            with EmulatedRig(session, transport=args.transport) as rig:
                pose = capture_static_pose(rig.board, 150)
                recorder = Recorder(
                    {"imu-board": rig.board, "polaris": rig.polaris},
                    paths[k],
                    overwrite=True,
                    notes=f"handtool demo: simulated {pool[k % len(pool)].name}, played by the emulators",
                    metadata={
                        "simulated": "handtool.datasets.simulate_session",
                        "surgeon": pool[k % len(pool)].name,
                    },
                    calibrations={"jaw": jaw, "static_pose": pose},
                )
                results[k] = recorder.record(seconds)
        except BaseException as err:
            errors.append(err)

    threads = [
        threading.Thread(target=one, args=(k,), daemon=True)
        for k in range(sizes["sessions"])
    ]
    for t in threads:
        t.start()
    bar = progress(
        total=round(seconds + 2),
        desc="recording",
        unit="s",
        bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s",
    )
    start = time.monotonic()
    while any(t.is_alive() for t in threads):
        time.sleep(0.25)
        bar.n = min(round(time.monotonic() - start), bar.total)
        bar.refresh()
    bar.close()
    if errors:
        raise errors[0]
    for k in sorted(results):
        status(f"  {paths[k].name}: {results[k]}")
    return paths


def _record_real(
    args: argparse.Namespace, sizes: dict[str, Any], rec_dir: Path
) -> list[Path]:
    """Record real devices, one session after the other, asking the operator."""
    from ..calibration import calibrate_jaw, capture_static_pose
    from ..recording import Recorder
    from ._record import record_session

    # an ended stdin: "needs an interactive terminal", not EOFError
    ask = operator_prompt(
        "demo", "or leave out --board and --tracker for the emulators"
    )
    board = make_device(args.board)
    tracker = make_device(args.tracker, tools=args.tools)
    paths = []
    with board, tracker:
        status(
            "jaw calibration: set the needle holder's jaw with gauge blocks when asked"
        )
        jaw = calibrate_jaw(board, prompt=ask)
        jaw.save(rec_dir / "jaw.json")
        for k in range(sizes["sessions"]):
            ask(
                f"session {k + 1}/{sizes['sessions']}: hold the static pose (hand flat, fingers together), press Enter"
            )
            pose = capture_static_pose(board)  # drops frames from before the prompt
            ask("pick up the instrument; press Enter to start recording")
            path = rec_dir / f"rec{k + 1}.mcap"
            recorder = Recorder(
                {"imu-board": board, "polaris": tracker},
                path,
                overwrite=True,
                notes=f"handtool demo session {k + 1}",
                calibrations={"jaw": jaw, "static_pose": pose},
            )
            status(
                f"  {path.name}: {record_session(recorder, sizes['seconds'], desc=f'session {k + 1}')}"
            )
            paths.append(path)
    return paths


# -------------------------------------------------------------- aligning
def _align(paths: list[Path]) -> Any:
    from ..alignment import build_dataset

    def on_session(rec: Any, a: Any) -> None:
        lag = (
            "not estimated"
            if a.lag is None
            else f"{a.lag.lag_s * 1e3:+.1f} ms"
            + ("" if a.lag.confident else " (not confident; 0 applied)")
        )
        cover = ", ".join(
            f"{k} {100 * v['mask'].mean():.0f} %" for k, v in a.tools.items()
        )
        status(
            f"  {a.name}: {len(a)} grid points at {a.rate:g} Hz; glove-tracker lag {lag}; tracker visible {cover}"
        )

    # each session with its own stored jaw calibration and static pose
    data = build_dataset(
        [str(p) for p in paths],
        representation="angles",
        names=[p.stem for p in paths],
        skip_s=2.0,
        on_session=on_session,
    )
    status(
        f"  {len(data):,} rows from {data.n_sessions} recorded sessions ({data.meta['n_dropped']} invalid rows dropped)"
    )
    return data


def _plain(ds: Any) -> Any:
    """The dataset without per-row metadata, so sources can be joined."""
    from ..dataset import Dataset

    meta = {
        k: v for k, v in ds.meta.items() if k not in ("rows", "parts", "static_pose")
    }
    meta["session_names"] = list(ds.session_names)
    return Dataset(
        X=ds.X,
        y=ds.y,
        groups=ds.groups,
        t=ds.t,
        feature_names=ds.feature_names,
        target_names=ds.target_names,
        meta=meta,
    )


def _fit_lstm_windows(config: Any, data: Any) -> Any:
    """Shorten the LSTM's training windows when a session is shorter than one."""
    length = int(config.lstm_params.get("sequence_length", 64))
    shortest = int(np.bincount(data.groups)[np.unique(data.groups)].min())
    if shortest >= length:
        return config
    length = max(4, shortest)
    status(f"  the shortest session has {shortest} rows: LSTM windows of {length} rows")
    params = {**config.lstm_params, "sequence_length": length, "burn_in": length // 4}
    return config.replace(lstm_params=params)


# ------------------------------------------------------------------- run
def run(args: argparse.Namespace) -> int:
    from ..dataset import Dataset
    from ..datasets import make_hand_tool_dataset
    from ..estimators import one_torch_thread
    from ..report import StudyConfig, run_study, write_report
    from ._rig import emulated_jaw_calibration, instrument_gauge, surgeon_pool

    real = bool(args.board or args.tracker)
    if real and not (args.board and args.tracker):
        raise ValueError(
            "give both --board URL and --tracker URL for a demo on real devices (or neither)."
        )
    sizes = _sizes(args)
    if real and sizes["sessions"] < 3:
        raise ValueError(
            f"--sessions {sizes['sessions']}: on real devices the demo needs at least 3 sessions (train, choose, test)."
        )
    out = Path(args.output)
    _refuse_a_used_folder(out, args.overwrite)
    rec_dir = out / "recordings"
    rec_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    n_steps = 4 if real else 5 + bool(sizes["sim_sessions"])
    step = iter(range(1, n_steps + 1))

    def header(text: str) -> None:
        status(f"[{next(step)}/{n_steps}] {text}")

    if real:
        header(
            f"recording {sizes['sessions']} sessions of {sizes['seconds']:g} s from {args.board} and {args.tracker}"
        )
        paths = _record_real(args, sizes, rec_dir)
    else:
        pool = surgeon_pool(3, args.seed)
        header(
            "calibrating the simulated needle holder's jaw gauge through the emulated board (real driver)"
        )
        jaw = emulated_jaw_calibration(instrument_gauge(args.seed), say=status)
        gauge = instrument_gauge(args.seed)
        test = np.linspace(1.0, 29.0, 15)
        err = np.abs(jaw.apply(gauge.counts(test)) - test).max()
        status(
            f"  fitted counts -> degrees at {', '.join(f'{a:g}' for a in jaw.angles)} deg; largest error against the true gauge {err:.2f} deg"
        )
        header(
            f"recording {sizes['sessions']} simulated sessions of {sizes['seconds']:g} s side by side: "
            f"simulator -> {args.transport} emulators -> real drivers -> Recorder (real time; static pose captured first)"
        )
        paths = _record_simulated(args, sizes, rec_dir, pool, jaw)
    header(
        "aligning the recordings: clock models, glove-tracker lag, 30 Hz grid, gaps dropped"
    )
    recorded = _align(paths)
    recorded_names = list(recorded.session_names)
    recorded.save(out / "recorded.npz")

    parts = [_plain(recorded)]
    provenance = [
        f"- **recorded** ({', '.join(recorded_names)}): {len(recorded):,} rows, "
        + (
            "real devices"
            if real
            else f"simulated surgeons played by the emulators over {args.transport}, read by the real drivers"
        )
        + ", recorded to MCAP by the Recorder, aligned by handtool.alignment"
    ]
    if not real and sizes["sim_sessions"]:
        header(
            f"simulating {sizes['sim_sessions']} more sessions of {sizes['sim_seconds']:g} s for training (the simulator's quick path)"
        )
        direct = make_hand_tool_dataset(
            n_sessions=sizes["sim_sessions"],
            duration_s=sizes["sim_seconds"],
            surgeons=pool,
            random_state=args.seed,
        )
        provenance.append(
            f"- **simulated directly** ({direct.n_sessions} sessions): {len(direct):,} rows from "
            "make_hand_tool_dataset (the same surgeons and physics, perfectly aligned), used for training only"
        )
        parts.insert(0, _plain(direct))
    data = Dataset.concatenate(parts) if len(parts) > 1 else parts[0]
    tests = recorded_names[1:] if len(recorded_names) > 1 else recorded_names
    header(
        f"training and evaluating: DFNN and LSTM (sweep), baselines; tested on recorded session(s) {', '.join(tests)}"
    )
    config = (StudyConfig.quick if args.quick else StudyConfig.demo)(
        random_state=args.seed, n_jobs=args.n_jobs
    )
    config = _fit_lstm_windows(config, data)
    with one_torch_thread():
        results = run_study(data, config=config, test_sessions=tests, log=status)
    header(f"writing the report, the figures and the fitted models to {out}/")
    for label, key in (("DFNN", "dfnn"), ("LSTM", "lstm")):
        save_model(
            results.models[label],
            out / f"{key}.handtool",
            {
                "estimator": key,
                "representation": "joint_angles",
                "feature_names": results.data["feature_names"],
                "target_names": results.data["target_names"],
                "target_units": ["deg"] * len(results.data["target_names"]),
                "train_sessions": results.data["train_sessions"],
                "held_out_scores": {
                    **results.table.get(label, {}),
                    "sessions": list(tests),
                },
                "data": "handtool demo",
            },
            overwrite=True,  # the demo's own folder, rewritten on every run
        )
    preamble = "Where the data came from:\n\n" + "\n".join(provenance)
    path = write_report(
        results,
        out,
        title="handtool demo: the study on recorded sessions",
        preamble=preamble,
    )
    print()
    print(
        f"Table 1: held-out recorded session(s) {', '.join(tests)} ({results.data['test_rows']:,} rows)"
    )
    print(results.table_text)
    print()
    print("where the data came from:")
    print("\n".join(provenance))
    print(
        f"best architectures: DFNN l={results.sweep['best']['dfnn'][0]} n={results.sweep['best']['dfnn'][1]}, LSTM l={results.sweep['best']['lstm'][0]} n={results.sweep['best']['lstm'][1]}"
    )
    print(
        f"report: {path}; models: {out / 'dfnn.handtool'}, {out / 'lstm.handtool'}; recordings: {rec_dir}/"
    )
    print(
        f"next: handtool teleop {out / 'dfnn.handtool'} --simulate --sink stdout --duration 5"
    )
    status(f"demo finished in {time.perf_counter() - started:.0f} s")
    return 0
