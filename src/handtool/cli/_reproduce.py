"""``handtool reproduce``: the study, end to end, as a Markdown report."""

from __future__ import annotations

import argparse
from pathlib import Path

from ._common import (
    add_command,
    check_study_flags,
    load_dataset,
    progress,
    refuse_overwrite,
    status,
)

EXAMPLE = """\
handtool reproduce --quick -o report/          # a first look, seconds
handtool reproduce -o report/                  # the study's full protocol on the simulator
handtool reproduce --data data.npz -o report/  # on recorded sessions ('handtool align')
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "reproduce",
        help="reproduce the study as a Markdown report with figures",
        description=(
            "Run the study end to end and write report.md, PNG figures and "
            "results.json to a folder: error (normalised MSE) and prediction time "
            "against layers l and units n for the DFNN and the LSTM; Table 1 for "
            "them and the baselines (tree, SVR, linear, scikit-learn MLP); joint "
            "importance by tree MDI and by permutation on held-out sessions; the "
            "networks on the 5 most important joints and on 5 principal components; "
            "predicted against measured over a held-out stretch; and the study's "
            "random 80/20 split against session-held-out scores. On the simulator by "
            "default (six 56 s sessions, about 10,000 rows, as in the study), or on a "
            "data set file. By default the study's full protocol: every network trained "
            "for 200 epochs, the architecture chosen by grouped cross-validation over "
            "the training sessions (GroupKFold, 5 folds or one per training session), "
            "the 4 x 4 sweep's candidates and folds trained together in one batch; "
            "--quick is a small version for a first look."
        ),
        example=EXAMPLE,
    )
    p.add_argument(
        "--data",
        help="a data set file (.npz or --csv from 'handtool align'); default: the simulator",
    )
    p.add_argument(
        "-o",
        "--output",
        default="out/report",
        help="output folder (default out/report/)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a small study: 2 x 2 grid, 4 epochs, small data (seconds)",
    )
    p.add_argument(
        "--layers",
        type=int,
        nargs="+",
        help="hidden layers l of the sweep (default 1 2 3 4)",
    )
    p.add_argument(
        "--units",
        type=int,
        nargs="+",
        help="units n of the sweep (default 10 20 40 80)",
    )
    p.add_argument(
        "--epochs",
        type=int,
        help="training epochs of every network (default 200; --quick 4)",
    )
    p.add_argument(
        "--cv",
        type=int,
        help=(
            "GroupKFold folds over the training sessions that choose the "
            "architecture (default 5; at most one per training session)"
        ),
    )
    p.add_argument(
        "--test-sessions",
        nargs="+",
        help="held-out sessions, by name or index (default two spread over the order: the 2nd and 6th of six)",
    )
    p.add_argument(
        "--n-jobs",
        type=int,
        help=(
            "networks' stacks trained at once in worker processes, or chunks of "
            "the sweep sent to dask workers with --scheduler (default -1: every "
            "core or dask worker thread; 1, and --quick's default: all in this process)"
        ),
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="send the sweep's chunks to a dask cluster, e.g. tcp://10.0.0.5:8786 ('local': a local one)",
    )
    p.add_argument(
        "--no-figures", action="store_true", help="write the Markdown and JSON only"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a report already in the output folder",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..estimators import one_torch_thread
    from ..report import FIGURES, StudyConfig, reproduce
    from ._sweep import dask_backend

    changes = {"random_state": args.seed}
    for flag, key in (
        ("layers", "layers"),
        ("units", "units"),
        ("epochs", "max_epochs"),
        ("cv", "cv_folds"),
        ("n_jobs", "n_jobs"),
    ):
        value = getattr(args, flag)
        if value is not None:
            changes[key] = value
    check_study_flags(args)
    if args.n_jobs is None and (args.scheduler or not args.quick):
        # Every core (with --scheduler: one chunk per worker thread); --quick's
        # networks train faster than worker processes start.
        changes["n_jobs"] = -1
    config = StudyConfig.quick(**changes) if args.quick else StudyConfig(**changes)
    outputs = ("report.md", "results.json", *(() if args.no_figures else FIGURES))
    for name in outputs:  # checked before the study runs
        refuse_overwrite("-o", Path(args.output) / name, args.overwrite)
    data = load_dataset(args.data) if args.data else None
    tests = None
    if args.test_sessions:
        tests = [int(s) if s.isdigit() else s for s in args.test_sessions]
    with dask_backend(args.scheduler), one_torch_thread():
        results, path = reproduce(
            data,
            args.output,
            quick=args.quick,
            config=config,
            test_sessions=tests,
            figures=not args.no_figures,
            progress=progress,
        )
    print(results.table_text)
    status(f"report written to {path} ({sum(results.timings.values()):.0f} s)")
    print(path)
    return 0
