"""The study's glove: 12 IMUs and 15 joints."""

from __future__ import annotations

from ._model import HandModel, Joint, Sensor


def default_hand_model() -> HandModel:
    """The study's glove: 12 IMUs and 15 joints.

    Sensors (column order): forearm, hand, th_base, th_metacarpal,
    th_proximal, th_distal, ff_proximal, ff_middle, ff_distal, mf_proximal,
    mf_middle, mf_distal. Joints, in the study's order: ff (index) and mf
    (middle finger) j1 DIP flexion, j2 PIP flexion, j3 MCP flexion, j4 MCP
    abduction; th (thumb) j1 IP flexion, j2/j3 MCP flexion/abduction, j4/j5
    CMC flexion/abduction; wr (wrist, forearm to hand) j1 flexion, j2
    deviation.

    Returns
    -------
    model : HandModel

    Examples
    --------
    >>> " ".join(default_hand_model().joint_names)
    'ff_j1 ff_j2 ff_j3 ff_j4 mf_j1 mf_j2 mf_j3 mf_j4 th_j1 th_j2 th_j3 th_j4 th_j5 wr_j1 wr_j2'
    """
    return _DEFAULT


def _build_default() -> HandModel:
    sensors = [
        Sensor("forearm", None, "dorsal forearm, near the elbow"),
        Sensor("hand", "forearm", "back of the hand, over the metacarpals"),
        Sensor("th_base", "hand", "thenar eminence, over the trapezium"),
        Sensor("th_metacarpal", "th_base", "thumb metacarpal (distal to the CMC)"),
        Sensor(
            "th_proximal", "th_metacarpal", "thumb proximal phalanx (distal to the MCP)"
        ),
        Sensor("th_distal", "th_proximal", "thumb distal phalanx"),
        Sensor("ff_proximal", "hand", "index proximal phalanx"),
        Sensor("ff_middle", "ff_proximal", "index middle phalanx"),
        Sensor("ff_distal", "ff_middle", "index distal phalanx"),
        Sensor("mf_proximal", "hand", "middle finger proximal phalanx"),
        Sensor("mf_middle", "mf_proximal", "middle finger middle phalanx"),
        Sensor("mf_distal", "mf_middle", "middle finger distal phalanx"),
    ]
    joints = []
    for f, label in (("ff", "index"), ("mf", "middle finger")):
        joints += [
            Joint(
                f"{f}_j1",
                f"{f}_middle",
                f"{f}_distal",
                0,
                "YZX",
                (-10.0, 80.0),
                f"{label} DIP flexion",
            ),
            Joint(
                f"{f}_j2",
                f"{f}_proximal",
                f"{f}_middle",
                0,
                "YZX",
                (-5.0, 100.0),
                f"{label} PIP flexion",
            ),
            Joint(
                f"{f}_j3",
                "hand",
                f"{f}_proximal",
                0,
                "YZX",
                (-20.0, 90.0),
                f"{label} MCP flexion",
            ),
            Joint(
                f"{f}_j4",
                "hand",
                f"{f}_proximal",
                1,
                "YZX",
                (-25.0, 25.0),
                f"{label} MCP abduction",
            ),
        ]
    joints += [
        Joint(
            "th_j1",
            "th_proximal",
            "th_distal",
            0,
            "YZX",
            (-15.0, 80.0),
            "thumb IP flexion",
        ),
        Joint(
            "th_j2",
            "th_metacarpal",
            "th_proximal",
            0,
            "YZX",
            (-10.0, 60.0),
            "thumb MCP flexion",
        ),
        Joint(
            "th_j3",
            "th_metacarpal",
            "th_proximal",
            1,
            "YZX",
            (-15.0, 15.0),
            "thumb MCP abduction",
        ),
        Joint(
            "th_j4",
            "th_base",
            "th_metacarpal",
            0,
            "YZX",
            (-20.0, 50.0),
            "thumb CMC flexion",
        ),
        Joint(
            "th_j5",
            "th_base",
            "th_metacarpal",
            1,
            "YZX",
            (-10.0, 60.0),
            "thumb CMC abduction",
        ),
        Joint("wr_j1", "forearm", "hand", 0, "YZX", (-70.0, 70.0), "wrist flexion"),
        Joint("wr_j2", "forearm", "hand", 1, "YZX", (-30.0, 30.0), "wrist deviation"),
    ]
    return HandModel(sensors=tuple(sensors), joints=tuple(joints), name="study-12imu")


_DEFAULT = _build_default()
