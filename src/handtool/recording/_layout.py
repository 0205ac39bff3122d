"""The Foxglove layout that opens handtool's live view and recordings.

``docs/foxglove/handtool-layout.json`` is :func:`foxglove_layout`'s text
(a test keeps them the same); import it in Foxglove with ``Layouts ->
Import from file``. It is built with ``foxglove.layouts`` of the
``foxglove-sdk``.
"""

from __future__ import annotations

__all__ = ["LAYOUT_TOPICS", "foxglove_layout"]

#: Every topic the layout's panels name (the 3D panel takes the transforms of
#: ``/glove/tf`` by itself).
LAYOUT_TOPICS = (
    "/glove/bones",
    "/glove/imus",
    "/polaris/wrist/pose",
    "/polaris/tool/pose",
    "/jaw",
    "/stats",
    "/teleop/command",
    "/teleop/measured",
)


def foxglove_layout() -> str:
    """The layout as JSON text: 3D hand and tools, jaw, IMUs, devices, teleop.

    Examples
    --------
    >>> import json
    >>> layout = json.loads(foxglove_layout())
    >>> layout["content"]["type"], [t["title"] for t in layout["content"]["tabs"]]
    ('tabs', ['Hand, tool, jaw', 'Devices', 'Teleop'])
    """
    import foxglove.layouts as fl

    three_d = fl.ThreeDeePanel(
        title="Hand and tools (3D)",
        config=fl.ThreeDeeConfig(
            follow_tf="polaris",
            topics={
                "/glove/bones": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                "/polaris/wrist/pose": fl.BaseRendererPoseTopicSettings(
                    visible=True, type="axis", axis_scale=0.05
                ),
                "/polaris/tool/pose": fl.BaseRendererPoseTopicSettings(
                    visible=True, type="axis", axis_scale=0.05
                ),
            },
        ),
    )

    def plot(title: str, *series: tuple[str, str], y: str = "") -> fl.PlotPanel:
        return fl.PlotPanel(
            title=title,
            config=fl.PlotConfig(
                paths=[fl.PlotSeries(value=v, label=label) for v, label in series],
                show_legend=True,
                y_axis_label=y or None,
                following_view_width=10.0,
            ),
        )

    jaw = plot("Jaw angle", ("/jaw.angle_deg", "jaw (deg)"), y="deg")
    tool = plot(
        "Tool position (camera frame)",
        ("/polaris/tool/pose.pose.position.x", "x"),
        ("/polaris/tool/pose.pose.position.y", "y"),
        ("/polaris/tool/pose.pose.position.z", "z"),
        y="m",
    )
    imus = fl.TablePanel(
        title="IMUs: valid, calibration",
        config=fl.TableConfig(topic_path="/glove/imus.sensors"),
    )
    valid = fl.IndicatorPanel(
        title="IMUs valid",
        config=fl.IndicatorConfig(
            path="/glove/imus.valid",
            style="background",
            rules=[
                fl.IndicatorRule(
                    raw_value="12", operator=">=", color="#2e7d32", label="all 12 valid"
                )
            ],
            fallback_color="#c62828",
            fallback_label="an IMU is not valid",
        ),
    )
    stats = fl.RawMessagesPanel(
        title="Devices: rates, drops, corrupt",
        config=fl.RawMessagesConfig(topic_path="/stats", default_expanded=True),
    )
    command = plot(
        "Teleop command vs measured",
        ("/teleop/command.roll", "roll"),
        ("/teleop/command.pitch", "pitch"),
        ("/teleop/command.yaw", "yaw"),
        ("/teleop/command.jaw", "jaw"),
        ("/teleop/measured.roll", "roll measured"),
        ("/teleop/measured.pitch", "pitch measured"),
        ("/teleop/measured.yaw", "yaw measured"),
        ("/teleop/measured.jaw", "jaw measured"),
        y="deg",
    )
    safety = fl.StateTransitionsPanel(
        title="Teleop safety",
        config=fl.StateTransitionsConfig(
            paths=[
                fl.StateTransitionsSeries(
                    value="/teleop/command.engaged", label="engaged"
                ),
                fl.StateTransitionsSeries(value="/teleop/command.held", label="held"),
                fl.StateTransitionsSeries(
                    value="/teleop/command.clamped", label="clamped"
                ),
            ]
        ),
    )
    recording = fl.SplitContainer(
        direction="row",
        items=[
            fl.SplitItem(proportion=2, content=three_d),
            fl.SplitItem(
                proportion=1,
                content=fl.SplitContainer(
                    direction="column",
                    items=[
                        fl.SplitItem(content=jaw),
                        fl.SplitItem(content=tool),
                        fl.SplitItem(content=valid, proportion=0.3),
                        fl.SplitItem(content=imus),
                    ],
                ),
            ),
        ],
    )
    teleop = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=2, content=command),
            fl.SplitItem(content=safety),
        ],
    )
    layout = fl.Layout(
        content=fl.TabContainer(
            tabs=[
                fl.TabItem(title="Hand, tool, jaw", content=recording),
                fl.TabItem(title="Devices", content=stats),
                fl.TabItem(title="Teleop", content=teleop),
            ]
        )
    )
    import json

    return json.dumps(json.loads(layout.to_json()), indent=2) + "\n"
