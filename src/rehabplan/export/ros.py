"""The certified robot program and simulated runs as ROS 2 data: ``leg.urdf`` and MCAP files.

``rehabplan export ros DIR`` writes, beside the design's robot program:

``leg.urdf``
    The patient's leg and the robot base (:mod:`rehabplan.export.urdf`).
``program.mcap``
    The certified robot program (``robot_program.csv``) as ROS 2 messages (profile ``ros2``,
    ``ros2msg`` schemas, CDR), one message per topic and program sample, stamped with the
    program's time (``t = 0`` at the first sample; nanoseconds):

    ========================== ================================ ==============================
    topic                      type                             content
    ========================== ================================ ==============================
    /rehabplan/joint_states    sensor_msgs/msg/JointState       the 7 DOFs (rad, rad/s), then
                                                                the knee centre's two
                                                                translations (m, m/s)
    /rehabplan/foot_target     geometry_msgs/msg/PoseStamped    foot point, ``robot_base``
                                                                frame; orientation the base's
    /rehabplan/foot_wrench     geometry_msgs/msg/WrenchStamped  robot force (N), base axes, at
                                                                the ``foot_target`` frame;
                                                                zero torque
    /rehabplan/knee_shear      std_msgs/msg/Float64             the model's ‖knee shear‖ (N)
    /tf                        tf2_msgs/msg/TFMessage           every moving joint's frame and
                                                                ``robot_base → foot_target``
    /tf_static                 tf2_msgs/msg/TFMessage           ``pelvis → robot_base``,
                                                                ``foot → foot_point`` (once)
    /robot_description         std_msgs/msg/String              the URDF (once)
    ========================== ================================ ==============================

    A metadata record ``rehabplan`` holds the SHA-256s of the program's files and the
    certificate's summary.

The program is the certified one: without ``rate_hz``/``base_pose`` the folder's
``robot_program.csv`` is read back (its SHA-256 checked, :func:`~rehabplan.robot.program.read_robot_program`)
and re-certified against the design; with either, the robot program is first certified anew
at them (:func:`~rehabplan.robot.program.export_robot`, defaults 200 Hz and the default base
pose) and written with the ROS files.  Every file is written all-or-nothing.  The joint states
are the plan at the file's times, exactly as the certificate recomputes them; the knee shear is
the one the certificate checked at those samples (:attr:`~rehabplan.robot.certificate.Certificate.physics`),
not computed a second time.

Messages are encoded by :class:`~rehabplan.export.ros_cdr.CdrBatch` (the bytes of
``mcap_ros2``'s encoder, which takes about 100 µs a message against under 1 µs) and written a
chunk at a time by :func:`rehabplan.export.mcap_file.write_mcap` (the bytes of ``mcap``'s
writer, which takes about 8 µs a message; ``benchmarks/results/ros.md``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rehabplan import __version__
from rehabplan.errors import ConfigError, ModelError
from rehabplan.evaluation import Context
from rehabplan.export.mcap_file import Channel, Messages, Stream
from rehabplan.export.mcap_file import write_mcap as write_mcap_file
from rehabplan.export.ros_cdr import HEADER, CdrBatch
from rehabplan.export.ros_messages import definition
from rehabplan.export.urdf import BASE, JOINT_NAMES, LegUrdf, build_urdf
from rehabplan.io.files import atomic_directory
from rehabplan.io.program_folder import PROGRAM_FILE, LoadedDesign
from rehabplan.model.schema import N_DOF
from rehabplan.robot.certificate import Certificate, require_safe
from rehabplan.robot.program import (
    CSV_FILE,
    DEFAULT_BASE_POSE,
    JSON_FILE,
    BasePose,
    RobotProgram,
    export_robot,
    read_robot_program,
    recertify,
)
from rehabplan.robot.resampling import program_samples

URDF_FILE = "leg.urdf"
MCAP_FILE = "program.mcap"
FOOT_TARGET = "foot_target"
"""TF frame at the foot point with the base's axes (the wrench's frame)."""
JOINT_STATE, POSE, WRENCH, FLOAT64, STRING, TF = (
    "sensor_msgs/msg/JointState",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/WrenchStamped",
    "std_msgs/msg/Float64",
    "std_msgs/msg/String",
    "tf2_msgs/msg/TFMessage",
)
TOPICS = {
    "/rehabplan/joint_states": JOINT_STATE,
    "/rehabplan/foot_target": POSE,
    "/rehabplan/foot_wrench": WRENCH,
    "/rehabplan/knee_shear": FLOAT64,
    "/tf": TF,
    "/tf_static": TF,
    "/robot_description": STRING,
}
"""Topics of ``program.mcap`` and their message types."""
SIMULATION_TOPICS = TOPICS | {
    "/rehabplan/foot_wrench_measured": WRENCH,
    "/rehabplan/foot_wrench_applied": WRENCH,
    "/rehabplan/knee_shear_actual": FLOAT64,
    "/rehabplan/corrector_state": STRING,
}
"""Topics of a simulation's MCAP file: the program's, plus the force sensor's reading, the
force applied, the simulated leg's knee shear and the corrector's state."""
LATCHED = ("/tf_static", "/robot_description")
"""Topics published once, offered as transient-local (late subscribers get them on replay)."""


def qos_profile(latched: bool) -> str:
    """The ``offered_qos_profiles`` a channel of the ``ros2`` MCAP profile carries (rosbag2's
    YAML with numeric policies): keep-last, reliable, and transient-local (depth 1) for a
    latched topic, volatile (depth 10) otherwise; no deadline, lifespan or lease."""
    never = "    sec: 9223372036\n    nsec: 854775807\n"
    return (
        f"- history: 1\n  depth: {1 if latched else 10}\n  reliability: 1\n"
        f"  durability: {1 if latched else 2}\n"
        f"  deadline:\n{never}  lifespan:\n{never}  liveliness: 1\n"
        f"  liveliness_lease_duration:\n{never}  avoid_ros_namespace_conventions: false"
    )


IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def time_ns(time_s: np.ndarray) -> np.ndarray:
    """(n,) times (s) as integer nanoseconds."""
    return np.round(np.asarray(time_s, dtype=float) * 1e9).astype(np.int64)


def string_message(text: str) -> bytes:
    """The CDR bytes of one ``std_msgs/msg/String``."""
    data = text.encode("utf-8") + b"\0"
    return HEADER + len(data).to_bytes(4, "little") + data


def float64_messages(values: np.ndarray) -> Messages:
    """``std_msgs/msg/Float64`` messages of (n,) values."""
    batch = CdrBatch(len(values))
    batch.float64(values)
    return batch.messages()


def joint_state_messages(t_ns: np.ndarray, position: np.ndarray, velocity: np.ndarray) -> Messages:
    """``JointState`` messages: :data:`~rehabplan.export.urdf.JOINT_NAMES`, (n, 9) positions and
    velocities, no effort; ``frame_id`` empty (joint states have no frame)."""
    batch = CdrBatch(len(t_ns))
    batch.header(t_ns, "")
    batch.strings(JOINT_NAMES)
    batch.float64s(position)
    batch.float64s(velocity)
    batch.float64s(np.zeros((len(t_ns), 0)))
    return batch.messages()


def pose_messages(t_ns: np.ndarray, frame: str, position: np.ndarray) -> Messages:
    """``PoseStamped`` messages at (n, 3) positions (m), identity orientation."""
    batch = CdrBatch(len(t_ns))
    batch.header(t_ns, frame)
    batch.vector3(position)
    batch.quaternion(IDENTITY)
    return batch.messages()


def wrench_messages(t_ns: np.ndarray, frame: str, force: np.ndarray) -> Messages:
    """``WrenchStamped`` messages of (n, 3) forces (N), zero torque."""
    batch = CdrBatch(len(t_ns))
    batch.header(t_ns, frame)
    batch.vector3(force)
    batch.vector3(np.zeros_like(np.asarray(force, dtype=float)))
    return batch.messages()


def tf_messages(
    t_ns: np.ndarray,
    frames: list[tuple[str, str]],
    translation: np.ndarray,
    rotation: np.ndarray,
) -> Messages:
    """``TFMessage`` messages, each with one transform per (parent, child) of ``frames``.

    Parameters
    ----------
    translation, rotation : numpy.ndarray
        (n, F, 3) translations (m) and (n, F, 4) quaternions (x, y, z, w).
    """
    batch = CdrBatch(len(t_ns))
    batch.uint32(len(frames))
    for k, (parent, child) in enumerate(frames):
        batch.header(t_ns, parent)
        batch.string(child)
        batch.vector3(translation[:, k])
        batch.quaternion(rotation[:, k])
    return batch.messages()


@dataclass(frozen=True, eq=False)
class RosStream:
    """The samples of a program or a run, in the robot base frame where that applies.

    Attributes
    ----------
    time_s : numpy.ndarray
        (n,) sample times (s).
    q, qd : numpy.ndarray
        (n, 7) the leg's joint angles (rad) and velocities (rad/s).
    foot_target_m : numpy.ndarray
        (n, 3) the foot point to reach, base frame (m).
    wrenches_N : dict[str, numpy.ndarray]
        Topic → (n, 3) force (N), base axes, applied at the foot target.
    scalars : dict[str, numpy.ndarray]
        Topic → (n,) ``Float64`` values.
    texts : dict[str, list[str]]
        Topic → n ``String`` values.
    """

    time_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    foot_target_m: np.ndarray
    wrenches_N: dict[str, np.ndarray]
    scalars: dict[str, np.ndarray]
    texts: dict[str, list[str]]


def ros_streams(
    stream: RosStream, urdf: LegUrdf, topics: dict[str, str], path_name: str
) -> tuple[list[Channel], list[Stream]]:
    """The channels of ``topics`` (``ros2msg`` schemas, CDR, QoS profiles) and their messages:
    one per sample on every topic of ``stream``, one at the first sample on the latched ones.

    Raises
    ------
    ModelError
        If the sample times do not increase, or ``stream`` lacks a topic of ``topics`` (the
        message names ``path_name``).
    """
    t = time_ns(stream.time_s)
    n = t.size
    if n == 0 or np.any(np.diff(t) <= 0):
        raise ModelError(f"{path_name}: sample times must increase; nothing written")
    position, velocity = urdf.joint_states(stream.q, stream.qd)
    translation, rotation = urdf.transforms(position)
    parents = {j.name: (j.parent, j.child) for j in urdf.joints}
    frames = [parents[name] for name in JOINT_NAMES] + [(BASE, FOOT_TARGET)]
    tf_t = np.concatenate([translation, stream.foot_target_m[:, None, :]], axis=1)
    tf_r = np.concatenate([rotation, np.broadcast_to(IDENTITY, (n, 1, 4))], axis=1)
    per_sample: dict[str, Messages] = {
        "/rehabplan/joint_states": joint_state_messages(t, position, velocity),
        "/rehabplan/foot_target": pose_messages(t, BASE, stream.foot_target_m),
        "/tf": tf_messages(t, frames, tf_t, tf_r),
    }
    per_sample |= {
        topic: wrench_messages(t, FOOT_TARGET, f) for topic, f in stream.wrenches_N.items()
    }
    per_sample |= {topic: float64_messages(v) for topic, v in stream.scalars.items()}
    cache: dict[str, bytes] = {}
    per_sample |= {
        topic: Messages.of([cache.setdefault(s, string_message(s)) for s in values])
        for topic, values in stream.texts.items()
    }
    if set(per_sample) | set(LATCHED) != set(topics):
        raise ModelError(
            f"{path_name}: the data's topics {sorted(per_sample)} are not those of {sorted(topics)}"
        )
    static = urdf.fixed
    static_t = np.array([[j.xyz for j in static]])
    static_r = np.array([[urdf.fixed_transform(j)[1] for j in static]])
    static_frames = [(j.parent, j.child) for j in static]
    once = {
        "/tf_static": tf_messages(t[:1], static_frames, static_t, static_r),
        "/robot_description": Messages.of([string_message(urdf.to_xml())]),
    }
    names = list(topics)
    channels = [
        Channel(
            topic=topic,
            message_encoding="cdr",
            schema_name=datatype,
            schema_encoding="ros2msg",
            schema=definition(datatype).encode(),
            metadata={"offered_qos_profiles": qos_profile(topic in LATCHED)},
        )
        for topic, datatype in topics.items()
    ]
    streams = [
        Stream(names.index(topic), t[:1], np.zeros(1, dtype=np.int64), messages)
        for topic, messages in once.items()
    ] + [
        Stream(names.index(topic), t, np.arange(n, dtype=np.int64), messages)
        for topic, messages in per_sample.items()
    ]
    return channels, streams


def write_mcap(
    path: Path,
    stream: RosStream,
    urdf: LegUrdf,
    topics: dict[str, str],
    metadata: dict[str, str],
) -> dict[str, int]:
    """Write ``stream`` as an MCAP file of ``topics`` (profile ``ros2``, zstd chunks;
    :func:`ros_streams`, :func:`rehabplan.export.mcap_file.write_mcap`).

    Parameters
    ----------
    path : Path
        The file to write (inside an all-or-nothing folder: a failure leaves it partial).
    stream : RosStream
        The samples; every topic of ``topics`` but the latched ones must be in it.
    urdf : LegUrdf
        The leg: joint states and ``/tf`` from its joints, ``/tf_static`` from its fixed
        joints, ``/robot_description`` its document.
    topics : dict[str, str]
        Topic → message type (:data:`TOPICS` or :data:`SIMULATION_TOPICS`).
    metadata : dict[str, str]
        The ``rehabplan`` metadata record.

    Returns
    -------
    dict[str, int]
        Messages written per topic.
    """
    channels, streams = ros_streams(stream, urdf, topics, path.name)
    with path.open("wb") as fh:
        write_mcap_file(
            fh,
            profile="ros2",
            library=f"rehabplan {__version__}",
            channels=channels,
            streams=streams,
            metadata={"rehabplan": metadata},
        )
    return {channels[s.channel].topic: len(s.messages) for s in streams}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _certified(
    loaded: LoadedDesign, tmp: Path, rate_hz: float | None, base_pose: BasePose | None
) -> tuple[RobotProgram, Certificate, Path]:
    """The certified program to export, and the folder holding its files."""
    if rate_hz is None and base_pose is None:
        program = read_robot_program(loaded.folder)
        return program, require_safe(recertify(program, loaded)), Path(loaded.folder)
    certificate = export_robot(
        loaded,
        tmp,
        rate_hz=200.0 if rate_hz is None else rate_hz,
        base_pose=DEFAULT_BASE_POSE if base_pose is None else base_pose,
    )
    return read_robot_program(tmp), certificate, tmp


@dataclass(frozen=True)
class RosExport:
    """What ``export ros`` wrote.

    Attributes
    ----------
    certificate : Certificate
        The program's (re-computed) certificate.
    samples : int
        Program samples, hence messages per per-sample topic.
    messages : dict[str, int]
        Messages per topic.
    files : tuple[Path, ...]
        The files written.
    """

    certificate: Certificate
    samples: int
    messages: dict[str, int]
    files: tuple[Path, ...]


def export_ros(
    loaded: LoadedDesign,
    out_dir: str | Path | None = None,
    *,
    rate_hz: float | None = None,
    base_pose: BasePose | None = None,
) -> RosExport:
    """Write ``leg.urdf`` and ``program.mcap`` of the design's certified robot program.

    Parameters
    ----------
    loaded : LoadedDesign
        The design (:func:`rehabplan.io.program_folder.load_design`).
    out_dir : str or Path, optional
        Destination folder; default the design's own folder.
    rate_hz : float, optional
        Certify the robot program anew at this rate (100–1000 Hz) and write it too.
    base_pose : BasePose, optional
        Certify the robot program anew with this base pose and write it too.

    Returns
    -------
    RosExport

    Raises
    ------
    ConfigError
        If the folder holds no certified robot program (``robot_program.json``), or for a rate
        out of range.
    SafetyError
        If the program's CSV changed after certification, was made from another design, or
        fails its certificate; nothing is written.
    """
    out = Path(loaded.folder if out_dir is None else out_dir)
    with atomic_directory(out) as tmp:
        program, certificate, source = _certified(loaded, tmp, rate_hz, base_pose)
        context = Context.build(loaded.model, loaded.settings)
        base = program.base_pose
        force = base.vectors_to_pelvis(program.force_N)
        samples = program_samples(loaded.plan, context, program.time_s, force)
        if certificate.physics is None:  # not expected: the certificate computed it
            raise ModelError("the program's certificate holds no knee shear; nothing written")
        shear = certificate.physics.shear_N
        urdf = build_urdf(loaded.model, base)
        (tmp / URDF_FILE).write_text(urdf.to_xml(), encoding="utf-8")
        stream = RosStream(
            time_s=program.time_s,
            q=samples.q,
            qd=samples.qd,
            foot_target_m=program.position_m,
            wrenches_N={"/rehabplan/foot_wrench": program.force_N},
            scalars={"/rehabplan/knee_shear": shear},
            texts={},
        )
        shear_check = certificate.check("knee_shear_N")
        metadata = {
            "rehabplan_version": __version__,
            "robot_program_csv_sha256": _sha256(source / CSV_FILE),
            "robot_program_json_sha256": _sha256(source / JSON_FILE),
            "program_json_sha256": loaded.program_json_sha256,
            "model_file_sha256": loaded.model_file_sha256,
            "leg_urdf_sha256": _sha256(tmp / URDF_FILE),
            "certificate": json.dumps(
                {
                    "passed": certificate.passed,
                    "limits": len(certificate.checks),
                    "samples": certificate.samples,
                    "rate_hz": certificate.rate_hz,
                    "duration_s": certificate.duration_s,
                    "knee_shear_limit_N": shear_check.limit,
                    "knee_shear_min_margin_N": shear_check.min_margin,
                    "robot_force_min_margin_N": certificate.check("robot_force_N").min_margin,
                },
                sort_keys=True,
            ),
            "base_pose": json.dumps(base.to_dict(), sort_keys=True),
            "source": f"{PROGRAM_FILE} + {CSV_FILE} of {loaded.folder.name}",
        }
        messages = write_mcap(tmp / MCAP_FILE, stream, urdf, TOPICS, metadata)
        names = sorted(p.name for p in tmp.iterdir())
    return RosExport(
        certificate=certificate,
        samples=int(program.time_s.size),
        messages=messages,
        files=tuple(out / name for name in names),
    )


def write_simulation_mcap(
    path: Path, log: Any, loaded: LoadedDesign, base_pose: BasePose = DEFAULT_BASE_POSE
) -> dict[str, int]:
    """Write a simulated run (:class:`rehabplan.online.SimulationLog`) as MCAP.

    The program's topics carry the run: joint states of the simulated leg, the commanded foot
    point as the foot target, the commanded added force as the wrench and the corrector's
    certified knee shear for its command (NaN while stopping); beside them the force sensor's
    reading and the force applied, the simulated leg's own knee shear and the corrector's state
    (:data:`SIMULATION_TOPICS`).  Forces are given in the base frame's axes.

    Parameters
    ----------
    path : Path
        The file to write.
    log : SimulationLog
        The run.
    loaded : LoadedDesign
        Its design (model and resting posture of the joints not exercised).
    base_pose : BasePose
        The robot base's pose.

    Returns
    -------
    dict[str, int]
        Messages per topic.
    """
    context = Context.build(loaded.model, loaded.settings)
    n = len(log.time_s)
    if n == 0:
        raise ConfigError(f"{path.name}: the run has no steps")

    def full(part: np.ndarray, rest: np.ndarray) -> np.ndarray:
        arr = np.tile(rest, (n, 1))
        arr[:, context.joint_index] = part
        return arr

    urdf = build_urdf(loaded.model, base_pose)
    command = full(log.q_command, context.posture)
    stream = RosStream(
        time_s=np.asarray(log.time_s, dtype=float),
        q=full(log.q_actual, context.posture),
        qd=full(log.qd_actual, np.zeros(N_DOF)),
        foot_target_m=base_pose.points_to_base(urdf.foot_point(command)),
        wrenches_N={
            f"/rehabplan/foot_wrench{suffix}": base_pose.vectors_to_base(force)
            for suffix, force in (
                ("", log.force_command_N),
                ("_measured", log.force_measured_N),
                ("_applied", log.force_applied_N),
            )
        },
        scalars={
            "/rehabplan/knee_shear": np.asarray(log.knee_shear_command_N, dtype=float),
            "/rehabplan/knee_shear_actual": np.asarray(log.knee_shear_actual_N, dtype=float),
        },
        texts={"/rehabplan/corrector_state": [s.value for s in log.state]},
    )
    metadata = {
        "rehabplan_version": __version__,
        "program_json_sha256": loaded.program_json_sha256,
        "model_file_sha256": loaded.model_file_sha256,
        "scenario": log.scenario.name,
        "base_pose": json.dumps(base_pose.to_dict(), sort_keys=True),
        "events": json.dumps([[e.t_s, e.state.value, e.reason] for e in log.events]),
    }
    return write_mcap(Path(path), stream, urdf, SIMULATION_TOPICS, metadata)
