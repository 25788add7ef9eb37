"""A run of samples as ROS 2 data: the topics of rehabplan's MCAP files, their messages (CDR,
:class:`~rehabplan.export.ros_cdr.CdrBatch`) and the file (:func:`write_mcap`).

The topics and what they carry are listed in :mod:`rehabplan.export.ros`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rehabplan import __version__
from rehabplan.errors import ModelError
from rehabplan.export.mcap_file import Channel, Messages, Stream
from rehabplan.export.mcap_file import write_mcap as write_mcap_file
from rehabplan.export.ros_cdr import HEADER, CdrBatch
from rehabplan.export.ros_messages import definition
from rehabplan.export.urdf import BASE, JOINT_NAMES, LegUrdf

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
