"""Benchmark: ``export ros`` of a 60 s program at 1 kHz (issue 20).

The program is the tests' hand-built one (standard adult, hip 0→30°, knee 0→40°, T = 6 s,
shear limit 66 N; ``tests/test_safety_export.py``): its period is a whole number of 1 kHz
samples, so ten cycles are exactly 60 s and every cycle repeats the first one's states, which
the certificate evaluates once (:func:`rehabplan.robot.physics.program_physics`).  It is certified as a
robot program at 1 kHz over ten cycles (``export_robot``: the baseline, measured in the same
run), then exported with :func:`rehabplan.export.ros.export_ros` (read back, SHA-256 checked,
re-certified, the certificate's knee shear published, URDF, MCAP).  The ROS writing (URDF,
encoding, MCAP file) is also timed on its own.  The same export is timed for the same motion
with T = 6.000123 s, whose cycles do not repeat the first one's samples (every state distinct):
the cost of a program with no repeated state.  A second baseline in the same run: ``mcap_ros2``'s
per-message encoder on 3000 ``PoseStamped`` messages, against the batch encoder on the same
messages.  Wall-clock and CPU times are both given: the machine is shared.  Writes
``benchmarks/results/ros.md`` and prints it.

Usage: ``python benchmarks/bench_ros.py [DESIGN_DIR]`` (default: the hand-built program).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import io  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from rehabplan.evaluation import Context  # noqa: E402
from rehabplan.export.ros import (  # noqa: E402
    MCAP_FILE,
    TOPICS,
    RosStream,
    export_ros,
    pose_messages,
    time_ns,
    write_mcap,
)
from rehabplan.export.ros_messages import definition  # noqa: E402
from rehabplan.export.urdf import build_urdf  # noqa: E402
from rehabplan.io.outputs import write_program_outputs  # noqa: E402
from rehabplan.io.program_folder import load_design  # noqa: E402
from rehabplan.robot.program import export_robot, read_robot_program  # noqa: E402
from rehabplan.robot.resampling import program_samples  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "ros.md"
RATE_HZ = 1000.0
DURATION_S = 60.0
TARGET_S = 5.0
REFERENCE_SAMPLES = 3000


def _timed(fn, *args, **kwargs):
    """``fn``'s value, wall-clock seconds and this process's CPU seconds."""
    wall, cpu = time.perf_counter(), time.process_time()
    value = fn(*args, **kwargs)
    return value, (time.perf_counter() - wall, time.process_time() - cpu)


NON_REPEATING_PERIOD_S = 6.000123
"""Period (s) of the variant whose cycles do not repeat the first one's 1 kHz samples."""


def _design(folder: Path, period_s: float = 6.0) -> None:
    sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
    from test_safety_export import hand_built_program

    write_program_outputs(hand_built_program(period_s=period_s), folder, figures=False)


def _export_time(folder: Path) -> tuple[int, tuple[float, float]]:
    """Samples and (wall, CPU) seconds of ``export ros`` of a 60 s program at 1 kHz of the
    design in ``folder`` (its robot program written first, untimed)."""
    loaded = load_design(folder)
    export_robot(loaded, rate_hz=RATE_HZ, cycles=math.ceil(DURATION_S / loaded.plan.period))
    result, times = _timed(export_ros, loaded)
    return result.samples, times


def _reference_encoder(t_ns: np.ndarray, position: np.ndarray) -> float:
    """Seconds for mcap_ros2's per-message encoder to write ``PoseStamped`` messages."""
    from mcap_ros2.writer import Writer

    writer = Writer(io.BytesIO())
    schema = writer.register_msgdef(
        "geometry_msgs/msg/PoseStamped", definition("geometry_msgs/msg/PoseStamped")
    )
    start = time.perf_counter()
    for k in range(t_ns.size):
        stamp = {"sec": int(t_ns[k] // 10**9), "nanosec": int(t_ns[k] % 10**9)}
        message = {
            "header": {"stamp": stamp, "frame_id": "robot_base"},
            "pose": {"position": dict(zip("xyz", position[k])), "orientation": {"w": 1.0}},
        }
        writer.write_message("/rehabplan/foot_target", schema, message, log_time=int(t_ns[k]))
    writer.finish()
    return time.perf_counter() - start


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "design"
        if len(sys.argv) > 1:
            shutil.copytree(sys.argv[1], folder)
        else:
            _design(folder)
        loaded = load_design(folder)
        period = float(loaded.plan.period)
        cycles = math.ceil(DURATION_S / period)
        certificate, t_robot = _timed(export_robot, loaded, rate_hz=RATE_HZ, cycles=cycles)
        program = read_robot_program(folder)
        n = program.time_s.size
        context = Context.build(loaded.model, loaded.settings)
        force = program.base_pose.vectors_to_pelvis(program.force_N)
        samples = program_samples(loaded.plan, context, program.time_s, force)
        shear = np.zeros(n)  # the writing does not depend on the values

        def write_ros() -> dict[str, int]:
            urdf = build_urdf(loaded.model, program.base_pose)
            (Path(tmp) / "leg.urdf").write_text(urdf.to_xml())
            stream = RosStream(
                program.time_s,
                samples.q,
                samples.qd,
                program.position_m,
                {"/rehabplan/foot_wrench": program.force_N},
                {"/rehabplan/knee_shear": shear},
                {},
            )
            return write_mcap(Path(tmp) / "alone.mcap", stream, urdf, TOPICS, {"bench": "1"})

        counts, t_write = _timed(write_ros)
        result, t_export = _timed(export_ros, loaded)
        size_mb = (folder / MCAP_FILE).stat().st_size / 1e6
        variant = Path(tmp) / "variant"
        _design(variant, NON_REPEATING_PERIOD_S)
        n_variant, t_variant = _export_time(variant)
        t_ns = time_ns(program.time_s[:REFERENCE_SAMPLES])
        t_reference = _reference_encoder(t_ns, program.position_m[:REFERENCE_SAMPLES])
        _, (t_batch, _) = _timed(
            pose_messages, t_ns, "robot_base", program.position_m[:REFERENCE_SAMPLES]
        )
    messages = sum(counts.values())
    lines = [
        "# `export ros`: a 60 s program at 1 kHz",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores shared with other jobs "
        f"(one run; wall-clock times vary with the load, CPU times are this process's), Python {platform.python_version()}.",
        f"Program: the tests' hand-built program for the standard adult, T = {period:.3f} s, {cycles} cycles = {cycles * period:.1f} s at "
        f"{RATE_HZ:g} Hz, {n} samples; {messages} messages on {len(counts)} topics; "
        f"program.mcap {size_mb:.1f} MB (zstd chunks). Certificate: {len(certificate.checks)} limits, "
        f"passed = {result.certificate.passed}.",
        "",
        "| step | wall time (s) | CPU time (s) | CPU µs per sample |",
        "|---|---:|---:|---:|",
        *(
            f"| {label} | {wall:.2f} | {cpu:.2f} | {1e6 * cpu / n:.0f} |"
            for label, (wall, cpu) in (
                ("baseline: `export robot` (resample, correct, certify, write CSV/JSON)", t_robot),
                (
                    "`export ros`, whole (read, SHA-256, re-certify, knee shear, URDF, MCAP)",
                    t_export,
                ),
                ("`export ros`'s ROS writing alone (URDF, CDR encoding, MCAP file)", t_write),
            )
        ),
        f"| `export ros`, whole, T = {NON_REPEATING_PERIOD_S} s ({n_variant} samples, no cycle "
        f"repeats the first) | {t_variant[0]:.2f} | {t_variant[1]:.2f} | "
        f"{1e6 * t_variant[1] / n_variant:.0f} |",
        "",
        f"Target: the export under {TARGET_S:g} s. The whole export takes {t_export[1]:.2f} s "
        f"of CPU ({t_export[0]:.2f} s wall on the shared machine), "
        f"{'within' if t_export[1] < TARGET_S else 'over'} the target. The certificate's "
        "physics (inverse dynamics, muscle force distribution, knee load) runs once per "
        "distinct state (the ten cycles repeat the first one's), and its knee shear is the one "
        "published; the ROS writing, mostly the `mcap` writer's per-message Python work (about "
        f"8 µs a message, {messages} messages), takes {t_write[1]:.2f} s of it. A 60 s program "
        f"whose cycles repeat no state costs {t_variant[1]:.1f} s of CPU, "
        f"{'within' if t_variant[1] < TARGET_S else 'over'} the target: there the physics "
        "runs at every sample.",
        "",
        f"Encoder baseline ({REFERENCE_SAMPLES} `PoseStamped` messages, same run): "
        f"`mcap_ros2` per-message encoder {1e6 * t_reference / REFERENCE_SAMPLES:.1f} µs/message "
        f"(incl. its MCAP writing), batch CDR encoder {1e6 * t_batch / REFERENCE_SAMPLES:.2f} µs/message "
        "(encoding only; the MCAP writer adds about 10 µs/message).",
        "",
    ]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines), encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
