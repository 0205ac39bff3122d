"""The hand model: default joints, validation, persistence, kinematics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from handtool.exceptions import HandModelError
from handtool.hand import HandModel, Joint, Sensor, default_hand_model

STUDY_JOINTS = [
    "ff_j1",
    "ff_j2",
    "ff_j3",
    "ff_j4",
    "mf_j1",
    "mf_j2",
    "mf_j3",
    "mf_j4",
    "th_j1",
    "th_j2",
    "th_j3",
    "th_j4",
    "th_j5",
    "wr_j1",
    "wr_j2",
]


def test_default_model_has_the_studys_joints_in_order():
    model = default_hand_model()
    assert list(model.joint_names) == STUDY_JOINTS
    assert model.n_sensors == 12
    assert model.root == "forearm"
    assert model.axes_sensor == "hand"
    assert len(model.quaternion_feature_names) == 48
    assert model.quaternion_feature_names[4:8] == (
        "hand_qw",
        "hand_qx",
        "hand_qy",
        "hand_qz",
    )


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_save_load_round_trip(tmp_path, suffix):
    model = default_hand_model()
    loaded = HandModel.load(model.save(tmp_path / f"glove{suffix}"))
    assert loaded == model
    assert loaded.joints[0].description == model.joints[0].description


def _small(**changes):
    sensors = [Sensor("a"), Sensor("b", "a"), Sensor("c", "b")]
    joints = [Joint("j1", "a", "b", 0), Joint("j2", "b", "c", 0)]
    kwargs = {"sensors": sensors, "joints": joints, **changes}
    return HandModel(**kwargs)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (
            {"sensors": [Sensor("a"), Sensor("b", "zz"), Sensor("c", "b")]},
            "unknown parent 'zz'",
        ),
        (
            {"sensors": [Sensor("a", "c"), Sensor("b", "a"), Sensor("c", "b")]},
            "exactly one root",
        ),
        (
            {
                "sensors": [
                    Sensor("r"),
                    Sensor("a", "c"),
                    Sensor("b", "a"),
                    Sensor("c", "b"),
                ]
            },
            "cycle",
        ),
        ({"sensors": [Sensor("a"), Sensor("a", "a")]}, "duplicate sensor"),
        (
            {"joints": [Joint("j1", "a", "b", 0), Joint("j1", "b", "c", 0)]},
            "duplicate joint",
        ),
        ({"joints": [Joint("j1", "a", "nope", 0)]}, "unknown child sensor 'nope'"),
        ({"joints": [Joint("j1", "a", "c", 0)]}, "parent in the tree is 'b'"),
        ({"joints": [Joint("j1", "a", "b", 3)]}, "component=3"),
        ({"joints": [Joint("j1", "a", "b", 0, seq="XXY")]}, "seq='XXY'"),
        (
            {"joints": [Joint("j1", "a", "b", 0), Joint("j2", "a", "b", 0)]},
            "same Euler component",
        ),
        (
            {"joints": [Joint("j1", "a", "b", 0), Joint("j2", "a", "b", 1, seq="ZYX")]},
            "different sequences",
        ),
        ({"reference_sensor": "nope"}, "reference_sensor='nope'"),
        ({"joints": [Joint("j1", "a", "b", 0, range_deg=(5.0, 1.0))]}, "lower bound"),
    ],
)
def test_invalid_models_raise_clear_errors(changes, message):
    with pytest.raises(HandModelError, match=message):
        _small(**changes)


def test_load_rejects_garbage(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("sensors = [", encoding="utf-8")
    with pytest.raises(HandModelError, match="cannot parse"):
        HandModel.load(bad)
    unknown = tmp_path / "unknown.json"
    unknown.write_text('{"sensors": [], "joints": [], "colour": 1}', encoding="utf-8")
    with pytest.raises(HandModelError, match="unknown keys"):
        HandModel.load(unknown)


def test_a_custom_glove_from_a_file(tmp_path):
    path = tmp_path / "two.toml"
    path.write_text(
        """
name = "two-imu"
[[sensors]]
name = "forearm"
[[sensors]]
name = "hand"
parent = "forearm"
[[joints]]
name = "flex"
parent = "forearm"
child = "hand"
component = 0
[[joints]]
name = "dev"
parent = "forearm"
child = "hand"
component = 1
""",
        encoding="utf-8",
    )
    model = HandModel.load(path)
    assert model.joint_names == ("flex", "dev")
    assert model.edges() == [("forearm", "hand")]


joint_angles = st.lists(st.floats(-0.95, 0.95), min_size=15, max_size=15)


@given(joint_angles)
def test_forward_then_inverse_recovers_angles(fractions):
    model = default_hand_model()
    lo, hi = model.joint_ranges.T
    angles = lo + (np.asarray(fractions) + 1) / 2 * (hi - lo)
    root = Rotation.from_euler("xyz", [10, -20, 30], degrees=True)
    quats = model.segment_quaternions(angles[None], root=root)
    np.testing.assert_allclose(model.joint_angles(quats)[0], angles, atol=1e-8)
    rots = model.segment_rotations(angles[None], root=root)
    np.testing.assert_allclose(model.joint_angles(rots)[0], angles, atol=1e-8)


def test_flexion_bends_towards_the_palm():
    model = default_hand_model()
    angles = np.zeros((1, 15))
    angles[0, model.joint_names.index("ff_j3")] = 90.0
    rots = model.segment_rotations(angles)
    tip_axis = rots[model.sensor_index("ff_proximal")].apply([1.0, 0.0, 0.0])[0]
    np.testing.assert_allclose(tip_axis, [0.0, 0.0, -1.0], atol=1e-12)  # -z = palmar


def test_frozen_and_hashable():
    model = default_hand_model()
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.name = "x"  # type: ignore[misc]
    assert hash(model) == hash(HandModel.from_dict(model.to_dict()))


def test_kinematic_plan_is_public_and_read_only():
    model = default_hand_model()
    plan = model.kinematic_plan
    assert plan.order[0] == model.sensor_index(model.root)
    # every sensor after its parent; every joint read from exactly one edge slot
    position = {s: k for k, s in enumerate(plan.order)}
    assert all(position[plan.parents[i]] < position[i] for i in plan.order[1:]), (
        plan.order
    )
    columns = sorted(c for e in plan.edges for c in e.columns if c >= 0)
    assert columns == list(range(model.n_joints))
    assert sum(len(g.parents) for g in plan.groups) == len(plan.edges)
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.order = ()  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        plan.groups[0].parents[0] = 3
    with pytest.raises(AttributeError):
        model.kinematic_plan = plan  # type: ignore[misc]


def _scipy_forward(model, angles, root):
    """The tree walked with scipy's Rotation: the oracle of the kinematics."""
    plan = model.kinematic_plan
    n = len(angles)
    rots = [None] * model.n_sensors
    rots[plan.order[0]] = root
    for i in plan.order[1:]:
        parent = rots[plan.parents[i]]
        edge = [e for e in plan.edges if e.child == i]
        if not edge:
            rots[i] = parent
            continue
        euler = np.zeros((n, 3))
        for k, col in enumerate(edge[0].columns):
            if col >= 0:
                euler[:, k] = angles[:, col]
        rots[i] = parent * Rotation.from_euler(edge[0].seq, euler, degrees=True)
    return rots


@given(st.lists(joint_angles, min_size=1, max_size=4), st.sampled_from(["YZX", "xzy"]))
def test_kinematics_match_scipy(rows, seq):
    base = default_hand_model()
    model = HandModel(
        sensors=base.sensors,
        joints=[dataclasses.replace(j, seq=seq) for j in base.joints],
    )
    lo, hi = model.joint_ranges.T
    angles = lo + (np.asarray(rows) + 1) / 2 * (hi - lo)
    root = Rotation.from_euler("xyz", [[10, -20, 30]] * len(angles), degrees=True)
    ref = _scipy_forward(model, angles, root)
    quats = model.segment_quaternions(angles, root=root)
    for i, r in enumerate(ref):
        got = Rotation.from_quat(quats[:, i], scalar_first=True)
        assert np.all((got.inv() * r).magnitude() < 1e-9)
    # inverse: each joint from its edge's relative rotation, by scipy
    expected = np.empty_like(angles)
    for j, joint in enumerate(model.joints):
        p, c = model.sensor_index(joint.parent), model.sensor_index(joint.child)
        rel = ref[p].inv() * ref[c]
        expected[:, j] = rel.as_euler(joint.seq, degrees=True)[:, joint.component]
    np.testing.assert_allclose(model.joint_angles(quats), expected, atol=1e-8)
