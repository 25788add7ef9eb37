"""The ROS 2 export: the URDF's forward kinematics is the model's, program.mcap read back with
mcap-ros2-support equals the certified robot program, the batch CDR encoder writes the bytes of
mcap-ros2-support's own encoder, and bad or tampered input is refused with nothing written."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_safety_export import make_design_folder

import rehabplan as rp
from rehabplan.cli import main
from rehabplan.errors import ConfigError
from rehabplan.evaluation.context import Context
from rehabplan.export.ros import MCAP_FILE, URDF_FILE, export_ros, write_simulation_mcap
from rehabplan.export.ros_bag import SIMULATION_TOPICS, TOPICS
from rehabplan.export.ros_cdr import CdrBatch
from rehabplan.export.ros_messages import definition
from rehabplan.export.rotations import quaternion_matrix
from rehabplan.export.urdf import JOINT_NAMES, build_urdf
from rehabplan.io.program_folder import LoadedDesign, load_design
from rehabplan.robot.base_pose import DEFAULT_BASE_POSE, BasePose
from rehabplan.robot.physics import program_physics
from rehabplan.robot.program import (
    CSV_FILE,
    JSON_FILE,
    export_robot,
    read_robot_program,
)
from rehabplan.robot.resampling import ProgramSamples, program_samples

yourdfpy = pytest.importorskip("yourdfpy")
mcap_reader = pytest.importorskip("mcap.reader")
mcap_ros2_decoder = pytest.importorskip("mcap_ros2.decoder")
mcap_ros2_writer = pytest.importorskip("mcap_ros2.writer")

PER_SAMPLE = [t for t in TOPICS if t not in ("/tf_static", "/robot_description")]


@pytest.fixture(scope="module")
def design_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A design with its certified robot program (200 Hz, default base pose)."""
    folder = make_design_folder(tmp_path_factory.mktemp("ros") / "design")
    export_robot(load_design(folder))
    return folder


@pytest.fixture(scope="module")
def loaded(design_folder: Path) -> LoadedDesign:
    return load_design(design_folder)


@pytest.fixture(scope="module")
def exported(loaded: LoadedDesign, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("ros-out") / "ros"
    return export_ros(loaded, out), out


def _copy(folder: Path, tmp_path: Path) -> Path:
    out = tmp_path / "design"
    shutil.copytree(folder, out)
    return out


def _read(path: Path) -> tuple[dict[str, list], dict[str, list[int]], dict[str, dict[str, str]]]:
    """Decoded messages and log times per topic, and the metadata records, of an MCAP file."""
    messages: dict[str, list] = {}
    times: dict[str, list[int]] = {}
    with path.open("rb") as fh:
        reader = mcap_reader.make_reader(fh, decoder_factories=[mcap_ros2_decoder.DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            messages.setdefault(channel.topic, []).append(decoded)
            times.setdefault(channel.topic, []).append(message.log_time)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return messages, times, metadata


@pytest.fixture(scope="module")
def decoded(exported):
    return _read(exported[1] / MCAP_FILE)


# ---- the URDF ---------------------------------------------------------------------------------
@pytest.mark.parametrize("side", ["right", "left"])
def test_urdf_forward_kinematics_puts_the_foot_where_the_model_does(side: str) -> None:
    model = rp.build_model(rp.Patient(height_m=1.58, mass_kg=55.0, sex="female", side=side))
    urdf = build_urdf(model, BasePose.from_degrees(0.1, -1.1, 0.05, 80.0, 5.0, 95.0))
    rng = np.random.default_rng(3)
    q = rng.uniform(model.dof_ranges[:, 0], model.dof_ranges[:, 1], size=(40, 7))
    expected = model.foot_point(q)
    np.testing.assert_allclose(urdf.foot_point(q), expected, rtol=0, atol=1e-12)
    robot = yourdfpy.URDF.load(
        io.StringIO(urdf.to_xml()), load_meshes=False, build_collision_scene_graph=False
    )
    positions, _ = urdf.joint_states(q, np.zeros_like(q))
    for k in range(q.shape[0]):
        robot.update_cfg(dict(zip(JOINT_NAMES, positions[k])))
        tip = robot.get_transform("foot_point", "pelvis")[:3, 3]
        assert np.abs(tip - expected[k]).max() < 1e-9
    # the robot base frame is the program's: its origin and axes in the pelvis frame
    base = robot.get_transform("robot_base", "pelvis")
    pose = BasePose.from_degrees(0.1, -1.1, 0.05, 80.0, 5.0, 95.0)
    np.testing.assert_allclose(base[:3, 3], pose.origin_m, atol=1e-15)
    np.testing.assert_allclose(base[:3, :3], pose.rotation, atol=1e-12)


def test_urdf_has_the_seven_dofs_with_their_limits_the_knee_pair_and_the_segment_inertias(
    standard_model: rp.LegModel,
) -> None:
    urdf = build_urdf(standard_model, DEFAULT_BASE_POSE)
    robot = yourdfpy.URDF.load(io.StringIO(urdf.to_xml()), load_meshes=False)
    joints = robot.robot.joints
    kinds = {j.name: j.type for j in joints}
    assert sorted(robot.actuated_joint_names) == sorted(JOINT_NAMES)
    for i, name in enumerate(standard_model.dof_names):
        assert kinds[name] == "revolute"
        limit = next(j.limit for j in joints if j.name == name)
        np.testing.assert_allclose([limit.lower, limit.upper], standard_model.dof_ranges[i])
    assert kinds["knee_translation_x"] == kinds["knee_translation_y"] == "prismatic"
    links = {link.name: link for link in robot.robot.links}
    inertia = standard_model.scaled.inertia
    for k, name in enumerate(("femur", "tibia", "foot")):
        assert links[name].inertial.mass == pytest.approx(inertia.mass[k], rel=1e-15)
        np.testing.assert_allclose(links[name].inertial.inertia, inertia.inertia[k], rtol=1e-15)
        assert links[name].visuals and links[name].collisions
    # the knee translations over the knee's range stay inside the prismatic limits
    q = np.zeros((50, 7))
    q[:, 3] = np.linspace(*standard_model.dof_ranges[3], 50)
    positions, _ = urdf.joint_states(q, np.zeros_like(q))
    for k, name in enumerate(JOINT_NAMES[7:], start=7):
        limit = next(j.limit for j in joints if j.name == name)
        assert np.all((positions[:, k] >= limit.lower) & (positions[:, k] <= limit.upper))
        assert np.ptp(positions[:, k]) > 1e-3  # the knee centre does move


def test_knee_translation_rates_are_the_derivatives_of_the_positions(
    standard_model: rp.LegModel,
) -> None:
    urdf = build_urdf(standard_model, DEFAULT_BASE_POSE)
    t = np.linspace(0.0, 1.0, 2001)
    q = np.zeros((t.size, 7))
    q[:, 3] = 0.2 + 1.5 * np.sin(t) ** 2
    qd = np.zeros_like(q)
    qd[:, 3] = 1.5 * np.sin(2 * t)
    positions, rates = urdf.joint_states(q, qd)
    numeric = np.gradient(positions[:, 7:], t, axis=0)
    np.testing.assert_allclose(rates[1:-1, 7:], numeric[1:-1], atol=1e-6)


# ---- the CDR encoder --------------------------------------------------------------------------
def test_batch_encoder_writes_the_bytes_of_mcap_ros2s_encoder() -> None:
    rng = np.random.default_rng(0)
    n = 4
    t = np.array([0, 5_000_000, 1_234_567_891, 60_000_000_000])
    pos, vel, vec = rng.normal(size=(n, 9)), rng.normal(size=(n, 9)), rng.normal(size=(n, 3))
    quat = rng.normal(size=(n, 4))
    names = ["a", "bc", "def", "ghij", "k", "l", "m", "n", "o"]

    def header(k: int, frame: str) -> dict:
        return {
            "stamp": {"sec": int(t[k] // 10**9), "nanosec": int(t[k] % 10**9)},
            "frame_id": frame,
        }

    cases = {
        "sensor_msgs/msg/JointState": (
            lambda b: (b.header(t, "x"), b.strings(names), b.float64s(pos), b.float64s(vel), b.float64s(np.zeros((n, 0)))),
            lambda k: {"header": header(k, "x"), "name": names, "position": list(pos[k]), "velocity": list(vel[k]), "effort": []},
        ),
        "geometry_msgs/msg/PoseStamped": (
            lambda b: (b.header(t, "robot_base"), b.vector3(vec), b.quaternion(quat)),
            lambda k: {"header": header(k, "robot_base"), "pose": {"position": dict(zip("xyz", vec[k])), "orientation": dict(zip("xyzw", quat[k]))}},
        ),
        "geometry_msgs/msg/WrenchStamped": (
            lambda b: (b.header(t, "foot_target"), b.vector3(vec), b.vector3(2 * vec)),
            lambda k: {"header": header(k, "foot_target"), "wrench": {"force": dict(zip("xyz", vec[k])), "torque": dict(zip("xyz", 2 * vec[k]))}},
        ),
        "std_msgs/msg/Float64": (lambda b: b.float64(vec[:, 0]), lambda k: {"data": vec[k, 0]}),
        "tf2_msgs/msg/TFMessage": (
            lambda b: (b.uint32(2), b.header(t, "p"), b.string("child1"), b.vector3(vec), b.quaternion(quat), b.header(t, "pq"), b.string("c"), b.vector3(-vec), b.quaternion(quat)),
            lambda k: {"transforms": [
                {"header": header(k, "p"), "child_frame_id": "child1", "transform": {"translation": dict(zip("xyz", vec[k])), "rotation": dict(zip("xyzw", quat[k]))}},
                {"header": header(k, "pq"), "child_frame_id": "c", "transform": {"translation": dict(zip("xyz", -vec[k])), "rotation": dict(zip("xyzw", quat[k]))}},
            ]},
        ),
    }  # fmt: skip
    for datatype, (fill, as_dict) in cases.items():
        batch = CdrBatch(n)
        fill(batch)
        buf = io.BytesIO()
        writer = mcap_ros2_writer.Writer(buf)
        schema = writer.register_msgdef(datatype, definition(datatype))
        for k in range(n):
            writer.write_message("/x", schema, as_dict(k), log_time=int(t[k]))
        writer.finish()
        buf.seek(0)
        reference = [m.data for _, _, m in mcap_reader.make_reader(buf).iter_messages()]
        assert list(batch.messages()) == reference, datatype


# ---- program.mcap -----------------------------------------------------------------------------
def test_program_mcap_has_one_message_per_sample_and_topic_stamped_with_program_time(
    exported, decoded, design_folder: Path
) -> None:
    result, _ = exported
    messages, times, _ = decoded
    program = read_robot_program(design_folder)
    n = program.time_s.size
    assert result.samples == n and set(messages) == set(TOPICS)
    expected_ns = np.round(program.time_s * 1e9).astype(np.int64)
    for topic in PER_SAMPLE:
        assert len(messages[topic]) == n == result.messages[topic]
        np.testing.assert_array_equal(times[topic], expected_ns)
    assert len(messages["/tf_static"]) == len(messages["/robot_description"]) == 1
    stamps = [
        m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        for m in messages["/rehabplan/foot_target"]
    ]
    np.testing.assert_array_equal(stamps, expected_ns)


def test_foot_targets_wrenches_and_joint_states_equal_the_certified_program(
    decoded, design_folder: Path, loaded: LoadedDesign
) -> None:
    messages, _, _ = decoded
    program = read_robot_program(design_folder)
    target = np.array(
        [
            [m.pose.position.x, m.pose.position.y, m.pose.position.z]
            for m in messages["/rehabplan/foot_target"]
        ]
    )
    force = np.array(
        [
            [m.wrench.force.x, m.wrench.force.y, m.wrench.force.z]
            for m in messages["/rehabplan/foot_wrench"]
        ]
    )
    torque = np.array(
        [
            [m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z]
            for m in messages["/rehabplan/foot_wrench"]
        ]
    )
    np.testing.assert_array_equal(target, program.position_m)
    np.testing.assert_array_equal(force, program.force_N)
    assert not torque.any()
    assert {m.header.frame_id for m in messages["/rehabplan/foot_target"]} == {"robot_base"}
    # joint states: the plan at the file's times, as the certificate recomputes them
    states = messages["/rehabplan/joint_states"]
    assert all(list(m.name) == list(JOINT_NAMES) for m in states[:3])
    position = np.array([m.position for m in states])
    velocity = np.array([m.velocity for m in states])
    context = Context.build(loaded.model, loaded.settings)
    samples = program_samples(
        loaded.plan, context, program.time_s, np.zeros((program.time_s.size, 3))
    )
    np.testing.assert_array_equal(position[:, :7], samples.q)
    np.testing.assert_array_equal(velocity[:, :7], samples.qd)
    # ... whose foot point is the program's foot target
    foot = DEFAULT_BASE_POSE.points_to_base(loaded.model.foot_point(position[:, :7]))
    np.testing.assert_allclose(foot, program.position_m, rtol=0, atol=5e-9)  # CSV: 9 digits
    # ... and which are the design's trajectory.csv: the first row, and the plan at its times
    trajectory = np.loadtxt(design_folder / "trajectory.csv", delimiter=",", skiprows=1)
    angle_columns = 1 + 3 * np.arange(7)
    np.testing.assert_allclose(position[0, :7], trajectory[0, angle_columns], rtol=1e-8, atol=1e-12)
    at_design = program_samples(
        loaded.plan, context, trajectory[:, 0], np.zeros((trajectory.shape[0], 3))
    )
    np.testing.assert_allclose(at_design.q, trajectory[:, angle_columns], rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(at_design.qd, trajectory[:, angle_columns + 1], rtol=1e-8, atol=1e-9)  # fmt: skip


def test_knee_shear_is_the_certificates_and_within_the_limit(
    exported, decoded, loaded: LoadedDesign
) -> None:
    result, _ = exported
    shear = np.array([m.data for m in decoded[0]["/rehabplan/knee_shear"]])
    check = result.certificate.check("knee_shear_N")
    assert shear.max() <= loaded.settings.limits.knee_shear_N + 1e-9
    assert check.limit - shear.max() == pytest.approx(check.min_margin, abs=1e-9)
    assert shear.min() >= 0.0 and np.ptp(shear) > 0.1


def _in_pelvis(frames: dict, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """Origin and axes of ``frame`` in the pelvis frame, through its TF parents."""
    if frame == "pelvis":
        return np.zeros(3), np.eye(3)
    parent, (t, r) = frames[frame]
    origin, rot = _in_pelvis(frames, parent)
    return origin + rot @ t, rot @ r


def test_tf_tree_puts_the_urdf_foot_point_on_the_foot_target(decoded, loaded: LoadedDesign) -> None:
    messages, _, _ = decoded

    def pose(transform) -> tuple[np.ndarray, np.ndarray]:
        t, r = transform.translation, transform.rotation
        return np.array([t.x, t.y, t.z]), quaternion_matrix(np.array([r.x, r.y, r.z, r.w]))

    static = {
        m.child_frame_id: (m.header.frame_id, pose(m.transform))
        for m in messages["/tf_static"][0].transforms
    }
    assert static["robot_base"][0] == "pelvis" and static["foot_point"][0] == "foot"
    for k in (0, len(messages["/tf"]) // 3, len(messages["/tf"]) - 1):
        frames = dict(static)
        frames |= {
            m.child_frame_id: (m.header.frame_id, pose(m.transform))
            for m in messages["/tf"][k].transforms
        }

        np.testing.assert_allclose(
            _in_pelvis(frames, "foot_point")[0], _in_pelvis(frames, "foot_target")[0], atol=5e-9
        )


def test_robot_description_and_metadata_name_the_files_and_the_certificate(
    exported, decoded, design_folder: Path
) -> None:
    result, out = exported
    messages, _, metadata = decoded
    assert messages["/robot_description"][0].data == (out / URDF_FILE).read_text()
    record = metadata["rehabplan"]
    sha = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    assert record["robot_program_csv_sha256"] == sha(design_folder / CSV_FILE)
    assert record["robot_program_json_sha256"] == sha(design_folder / JSON_FILE)
    assert record["program_json_sha256"] == sha(design_folder / "program.json")
    assert record["leg_urdf_sha256"] == sha(out / URDF_FILE)
    certificate = json.loads(record["certificate"])
    assert certificate["passed"] is True and certificate["samples"] == result.samples
    assert (
        certificate["knee_shear_min_margin_N"]
        == result.certificate.check("knee_shear_N").min_margin
    )
    assert sorted(p.name for p in out.iterdir()) == sorted([MCAP_FILE, URDF_FILE])


def test_a_rate_recertifies_and_writes_the_program_with_the_ros_files(
    loaded: LoadedDesign, tmp_path: Path
) -> None:
    out = tmp_path / "ros"
    result = export_ros(loaded, out, rate_hz=125.0)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [CSV_FILE, JSON_FILE, MCAP_FILE, URDF_FILE]
    )
    program = read_robot_program(out)
    assert program.rate_hz == 125.0 and result.samples == program.time_s.size
    assert result.samples == round(loaded.plan.period * 125.0) + 1
    messages, _, _ = _read(out / MCAP_FILE)
    assert len(messages["/rehabplan/foot_target"]) == result.samples


# ---- refusals ---------------------------------------------------------------------------------
def _cli(*args: str) -> int:
    return main(["export", "ros", *args])


def test_a_folder_without_a_certified_program_is_refused_naming_the_file(
    design_folder: Path, tmp_path: Path
) -> None:
    folder = _copy(design_folder, tmp_path)
    (folder / JSON_FILE).unlink()
    before = sorted(p.name for p in folder.iterdir())
    with pytest.raises(ConfigError, match="robot_program.json: not found"):
        export_ros(load_design(folder))
    assert _cli(str(folder)) == 2
    assert sorted(p.name for p in folder.iterdir()) == before


def test_a_tampered_program_is_refused_with_nothing_written(
    design_folder: Path, tmp_path: Path
) -> None:
    folder = _copy(design_folder, tmp_path)
    lines = (folder / CSV_FILE).read_text().splitlines()
    values = lines[5].split(",")
    values[7] = str(float(values[7]) + 1.0)  # one newton more force at one sample
    lines[5] = ",".join(values)
    (folder / CSV_FILE).write_text("\n".join(lines) + "\n")
    # the folder's recorded hashes are checked before anything is used: exit 2 naming the file
    with pytest.raises(ConfigError, match="robot_program.csv: SHA-256"):
        export_ros(load_design(folder))
    assert _cli(str(folder)) == 2
    assert not (folder / MCAP_FILE).exists() and not (folder / URDF_FILE).exists()
    # a program made from another design is refused too (its recorded program.json differs)
    folder2 = _copy(design_folder, tmp_path / "other")
    metadata = json.loads((folder2 / JSON_FILE).read_text())
    metadata["sha256"]["program_json"] = "0" * 64
    (folder2 / JSON_FILE).write_text(json.dumps(metadata))
    assert _cli(str(folder2)) == 2
    assert not (folder2 / MCAP_FILE).exists()


@pytest.mark.parametrize(
    "args, field",
    [
        (["--rate-hz", "50"], "--rate-hz"),
        (["--rate-hz", "2000"], "--rate-hz"),
        (["--rate-hz", "fast"], "--rate-hz"),
        (["--base-pose=1,2,3"], "--base-pose"),
        (["--base-pose=0,0,9,0,0,0"], "--base-pose"),
    ],
)
def test_bad_rates_and_base_poses_exit_2_naming_the_field(
    design_folder: Path, tmp_path: Path, capsys, args: list[str], field: str
) -> None:
    folder = _copy(design_folder, tmp_path)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    assert _cli(str(folder), *args) == 2
    assert field in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before


def test_cli_exports_the_folders_program(design_folder: Path, tmp_path: Path) -> None:
    folder = _copy(design_folder, tmp_path)
    before = (folder / CSV_FILE).read_bytes()
    assert _cli(str(folder)) == 0
    assert (folder / URDF_FILE).exists() and (folder / MCAP_FILE).exists()
    assert (folder / CSV_FILE).read_bytes() == before


# ---- the simulation log -----------------------------------------------------------------------
def test_simulation_mcap_carries_the_run_with_forces_and_corrector_state(
    loaded: LoadedDesign, tmp_path: Path
) -> None:
    from rehabplan.online import make_scenario, simulate

    scenario = make_scenario("force_spike", loaded.designed.cycle.period, seed=0)
    start = max(0.0, scenario.onset_s - 0.1)
    log = simulate(loaded, [scenario], 0.3, start_s=start)[0]
    path = tmp_path / "run.mcap"
    counts = write_simulation_mcap(path, log, loaded)
    messages, times, metadata = _read(path)
    n = log.time_s.size
    assert set(messages) == set(SIMULATION_TOPICS)
    for topic in set(SIMULATION_TOPICS) - {"/tf_static", "/robot_description"}:
        assert len(messages[topic]) == n == counts[topic]
    np.testing.assert_array_equal(times["/rehabplan/corrector_state"], np.round(log.time_s * 1e9))
    assert [m.data for m in messages["/rehabplan/corrector_state"]] == [s.value for s in log.state]
    for suffix, force in (
        ("", log.force_command_N),
        ("_measured", log.force_measured_N),
        ("_applied", log.force_applied_N),
    ):
        got = np.array(
            [
                [m.wrench.force.x, m.wrench.force.y, m.wrench.force.z]
                for m in messages[f"/rehabplan/foot_wrench{suffix}"]
            ]
        )
        np.testing.assert_allclose(got, DEFAULT_BASE_POSE.vectors_to_base(force), rtol=0, atol=1e-12)  # fmt: skip
    shear = np.array([m.data for m in messages["/rehabplan/knee_shear"]])
    np.testing.assert_array_equal(np.isnan(shear), np.isnan(log.knee_shear_command_N))
    context = Context.build(loaded.model, loaded.settings)
    actual = np.array([m.position for m in messages["/rehabplan/joint_states"]])
    np.testing.assert_array_equal(actual[:, context.joint_index], log.q_actual)
    assert metadata["rehabplan"]["scenario"] == "force_spike"


def test_certified_knee_shear_agrees_with_the_design_at_its_own_samples(
    loaded: LoadedDesign,
) -> None:
    ev = loaded.designed
    context = Context.build(loaded.model, loaded.settings)
    # two cycles: the second repeats the first's states, which are evaluated once
    states = [np.vstack([a, a]) for a in (ev.q, ev.qd, ev.qdd, ev.f_ext)]
    time_s = np.concatenate([ev.time_s, ev.time_s + ev.cycle.period])
    physics = program_physics(ProgramSamples(time_s, *states), context)
    expected = np.tile(ev.knee.shear_magnitude_N, 2)
    np.testing.assert_allclose(physics.shear_N, expected, rtol=1e-9, atol=1e-9)
    assert physics.feasible.all()


def test_channels_follow_the_mcap_ros2_profile(exported) -> None:
    _, out = exported
    with (out / MCAP_FILE).open("rb") as fh:
        reader = mcap_reader.make_reader(fh)
        summary = reader.get_summary()
        assert reader.get_header().profile == "ros2"
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
        assert schema.name == TOPICS[channel.topic]
        qos = channel.metadata["offered_qos_profiles"]
        latched = channel.topic in ("/tf_static", "/robot_description")
        assert f"durability: {1 if latched else 2}\n" in qos


def test_simulate_mcap_flag_writes_the_run_beside_its_csv(
    design_folder: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    args = ["simulate", str(design_folder), "--scenario", "stop_request", "--duration", "0.2"]
    assert main([*args, "--out", str(out), "--mcap"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == [f"simulation_stop_request.{ext}" for ext in ("csv", "mcap", "png")]
    messages, _, _ = _read(out / "simulation_stop_request.mcap")
    rows = (out / "simulation_stop_request.csv").read_text().splitlines()[1:]
    assert len(messages["/rehabplan/corrector_state"]) == len(rows)
    assert [m.data for m in messages["/rehabplan/corrector_state"]] == [
        r.split(",")[1] for r in rows
    ]
    assert main([*args, "--out", str(tmp_path / "plain")]) == 0
    assert not list((tmp_path / "plain").glob("*.mcap"))


def test_the_published_urdf_puts_the_foot_where_the_model_does_over_the_program(
    decoded, loaded: LoadedDesign
) -> None:
    messages, _, _ = decoded
    robot = yourdfpy.URDF.load(
        io.StringIO(messages["/robot_description"][0].data),
        load_meshes=False,
        build_collision_scene_graph=False,
    )
    states = messages["/rehabplan/joint_states"]
    picks = np.linspace(0, len(states) - 1, 60).astype(int)
    q = np.array([states[k].position[:7] for k in picks])
    expected = loaded.model.foot_point(q)
    for row, k in enumerate(picks):
        robot.update_cfg(dict(zip(states[k].name, states[k].position)))
        tip = robot.get_transform("foot_point", "pelvis")[:3, 3]
        assert np.abs(tip - expected[row]).max() < 1e-9


def test_a_stream_without_a_topics_data_is_an_error(
    standard_model: rp.LegModel, tmp_path: Path
) -> None:
    from rehabplan.errors import ModelError
    from rehabplan.export.ros_bag import RosStream, write_mcap

    n = 5
    stream = RosStream(
        time_s=np.arange(n) / 100.0,
        q=np.zeros((n, 7)),
        qd=np.zeros((n, 7)),
        foot_target_m=np.zeros((n, 3)),
        wrenches_N={"/rehabplan/foot_wrench": np.zeros((n, 3))},
        scalars={},
        texts={},
    )
    urdf = build_urdf(standard_model, DEFAULT_BASE_POSE)
    with pytest.raises(ModelError, match="topics"):
        write_mcap(tmp_path / "x.mcap", stream, urdf, TOPICS, {})
    backwards = dataclasses.replace(stream, time_s=stream.time_s[::-1].copy())
    with pytest.raises(ModelError, match="increase"):
        write_mcap(tmp_path / "y.mcap", backwards, urdf, TOPICS, {})
