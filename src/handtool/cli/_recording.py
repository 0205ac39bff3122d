"""``handtool recording``: check and repair session files."""

from __future__ import annotations

import argparse
from pathlib import Path

from ._common import add_command, status

EXAMPLE = """\
handtool recording check s01.mcap            # complete? what needs repair?
handtool recording recover s01.mcap -o s01-fixed.mcap
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "recording",
        help="check a session file, or repair a crashed or damaged one",
        description=(
            "check: read a session file the way 'read_session' does and say whether "
            "it is complete and what was lost. recover: copy every readable "
            "message, schema, channel, metadata record and attachment of a crashed "
            "(SIGKILL, power cut) or damaged file into a complete MCAP file with a "
            "summary and chunk index, which every MCAP reader opens, and report "
            "what was lost (like 'mcap recover')."
        ),
        example=EXAMPLE,
    )
    sub = p.add_subparsers(dest="action", metavar="<action>", required=True)
    check = add_command(
        sub,
        "check",
        help="is the file complete; what was lost",
        description="Read a session file and say whether it is complete, what it "
        "holds per topic, and what was lost; a file that other MCAP readers cannot "
        "open is named so, with the command that repairs it.",
        example="handtool recording check s01.mcap",
    )
    check.add_argument("file", help="the .mcap session file")
    check.set_defaults(func=run_check)
    rec = add_command(
        sub,
        "recover",
        help="write a complete, indexed copy of a crashed or damaged file",
        description="Copy every readable message, schema, channel, metadata record "
        "and attachment into a complete MCAP file (summary, chunk index, footer) "
        "that every MCAP reader opens, and report what was lost. The output is "
        "written under a temporary name and renamed when done.",
        example="handtool recording recover s01.mcap -o s01-fixed.mcap",
    )
    rec.add_argument("file", help="the crashed or damaged .mcap file")
    rec.add_argument("-o", "--output", required=True, help="the repaired copy")
    rec.add_argument("--overwrite", action="store_true", help="replace the output")
    rec.set_defaults(func=run_recover)


def _print_report(report: object) -> None:
    status(str(report))
    for problem in getattr(report, "problems", []):
        status(f"  - {problem}")


def run_check(args: argparse.Namespace) -> int:
    from ..recording import read_session

    report = read_session(args.file).report
    _print_report(report)
    for topic, n in report.messages_by_topic.items():
        print(f"{topic}\t{n}")
    return 0


def run_recover(args: argparse.Namespace) -> int:
    from ..recording import recover_recording

    report = recover_recording(args.file, args.output, overwrite=args.overwrite)
    _print_report(report)
    lost = report.lost_messages
    status(
        f"recovered {report.messages:,} messages to {args.output}"
        + (f"; {lost:,} known lost" if lost else "")
        + (
            f"; the last message is at {report.last_ns / 1e9:.3f} s (host clock): "
            "anything after it was never written"
            if not report.complete and report.last_ns is not None
            else ""
        )
    )
    print(Path(args.output))
    return 0
