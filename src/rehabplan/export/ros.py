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
from rehabplan.evaluation.context import Context
from rehabplan.export.ros_bag import SIMULATION_TOPICS, TOPICS, RosStream, write_mcap
from rehabplan.export.urdf import build_urdf
from rehabplan.io.files import atomic_directory
from rehabplan.io.program_folder import PROGRAM_FILE, LoadedDesign
from rehabplan.model.schema import N_DOF
from rehabplan.robot.base_pose import DEFAULT_BASE_POSE, BasePose
from rehabplan.robot.certificate import Certificate, require_safe
from rehabplan.robot.program import (
    CSV_FILE,
    JSON_FILE,
    RobotProgram,
    export_robot,
    read_robot_program,
    recertify,
)
from rehabplan.robot.resampling import program_samples

URDF_FILE = "leg.urdf"
MCAP_FILE = "program.mcap"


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
