"""Teleoperate: the glove drives an instrument, through a robot driver of your own.

Every glove frame goes through the model's real-time stepper; the command
(roll, pitch, yaw, jaw in degrees) is clamped to the instrument's range,
rate limited, held (never extrapolated) on sensor loss, and handed to a sink.
Here the sink is a small class standing in for a robot's driver; handtool
also ships UDP, stdout and MCAP sinks.

Real board and a model from ``handtool train``::

    python examples/teleoperate.py --board imu-board:///dev/ttyACM0 \
        --model dfnn.handtool --pose pose.json --seconds 60

No hardware: a small model is trained on the simulator, and the emulated
board plays a simulated surgeon::

    python examples/teleoperate.py --simulate --seconds 5
"""

from __future__ import annotations

import argparse
import contextlib

import numpy as np

import handtool.devices
from handtool.calibration import StaticPose, capture_static_pose
from handtool.datasets import make_hand_tool_dataset
from handtool.estimators import make_study_pipeline
from handtool.streaming import make_glove_stepper
from handtool.teleop import CommandSink, SafetyLimits, Teleoperator, ToolCommand


class RobotArm(CommandSink):
    """Stand-in for a robot's own driver: implement ``send`` (and ``close``)."""

    def __init__(self) -> None:
        self.received: list[ToolCommand] = []

    def send(self, command: ToolCommand) -> None:
        # A real driver would move the instrument here; a held command
        # (command.held) means: stay where you are.
        self.received.append(command)
        if command.seq % 50 == 0:
            print(
                f"  cmd {command.seq:5d}: roll {command.roll:7.2f} pitch {command.pitch:7.2f} "
                f"yaw {command.yaw:7.2f} jaw {command.jaw:5.2f}{'  HELD' if command.held else ''} "
                f"{' '.join(command.flags)}"
            )

    def close(self) -> None:
        print(f"robot: {len(self.received)} commands received")


def train_small_model(epochs: int):
    """A DFNN on simulated joint angles (the input handtool train also uses).

    The network trains with one torch thread (faster for small nets) and
    leaves the caller's setting as it was.
    """
    data = make_hand_tool_dataset(n_sessions=3, duration_s=20.0, random_state=0)
    return make_study_pipeline(
        "dfnn", max_epochs=epochs, batch_size=64, lr=3e-3, random_state=0
    ).fit(data.X, data.y)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--board", help="glove board URL")
    parser.add_argument(
        "--model", help="a model file from 'handtool train' (joint-angle input)"
    )
    parser.add_argument(
        "--pose", help="static-pose JSON from 'handtool calibrate pose'"
    )
    parser.add_argument(
        "--simulate",
        action="store_true",
        help="emulated board, model trained on the simulator",
    )
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument(
        "--epochs", type=int, default=20, help="--simulate: epochs of the small model"
    )
    args = parser.parse_args(argv)
    if not args.simulate and not (args.board and args.model):
        parser.error("give --board and --model, or --simulate")

    with contextlib.ExitStack() as stack:
        if args.simulate:
            from _simulated import emulated_rig

            model = train_small_model(args.epochs)
            rig = stack.enter_context(
                emulated_rig(args.seconds + 10.0, seed=3, tracker=False)
            )
            url = rig.board_url
        else:
            model = handtool.load_model(args.model)  # runs nothing from the file
            url = args.board
        board = stack.enter_context(handtool.devices.open(url))
        if args.pose:
            pose = StaticPose.load(args.pose)
        else:
            print("hold the static pose: hand flat, fingers extended and together")
            pose = capture_static_pose(board, 150)
        # Frames carry 12 quaternions; JointAngles with this session's static
        # pose turns them into the joint angles the model was trained on, as
        # handtool teleop does.
        stepper = make_glove_stepper(model, static_pose=pose)

        robot = stack.enter_context(RobotArm())
        limits = SafetyLimits(
            high=(180.0, 90.0, 180.0, 30.0), max_rate=(360.0, 360.0, 360.0, 120.0)
        )
        operator = Teleoperator(board, stepper, robot, limits=limits)
        stats = operator.run(duration_s=args.seconds)
    print(stats.status_line())
    print(
        f"latency p50 {stats.latency_us(50):.0f} us, p99 {stats.latency_us(99):.0f} us; "
        f"flags {stats.flags or 'none'}"
    )
    jaw = np.array([c.jaw for c in robot.received])
    assert jaw.size == 0 or (
        jaw.min() >= 0.0 and jaw.max() <= 30.0
    )  # clamped to the instrument
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
