"""Benchmark: ``export ros`` of a 60 s program at 1 kHz (issue 20).

Two programs, both the tests' hand-built motion (standard adult, hip 0→30°, knee 0→40°, shear
limit 66 N; ``tests/test_safety_export.py``), certified as robot programs at 1 kHz over
60 s (``export_robot``: the baseline, measured in the same run) and then exported with
:func:`rehabplan.export.ros.export_ros` (read back, SHA-256 checked, re-certified, the
certificate's knee shear published, URDF, MCAP):

* T = 6 s, a whole number of 1 kHz samples: every cycle repeats the first one's states, which
  the certificate's physics evaluates once (:func:`rehabplan.robot.physics.program_physics`);
* T = 6.000123 s: no sample repeats an earlier state (the usual case: a designed period is not
  a whole number of milliseconds), so the physics runs at every one of the 60 000 samples.

Beside them, in the same run and on the second program's states and messages:

* the muscle-path geometry (poses and path points, then lengths, moment arms and knee pull
  directions: compiled kernels, against the plain NumPy formulas they replace,
  ``tests/reference_paths.py``),
  and the whole ``model.analyse`` in the certificate's blocks of 2 048 states;
* the MCAP writing: the chunk writer (:func:`rehabplan.export.mcap_file.write_mcap`) against
  ``mcap``'s ``Writer`` fed message by message (the previous code path; the two files are
  compared byte for byte), and the chunk writer with each compression.

Numba's kernels come from the on-disk cache (one warm-up export first).  Wall-clock and CPU
times are both given: the machine is shared.  Writes ``benchmarks/results/ros.md`` and prints it.

Usage: ``python benchmarks/bench_ros.py``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import io  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
import reference_paths  # noqa: E402
from test_safety_export import hand_built_program  # noqa: E402

from rehabplan.evaluation.context import Context  # noqa: E402
from rehabplan.export.mcap_file import write_mcap  # noqa: E402
from rehabplan.export.ros import MCAP_FILE, export_ros  # noqa: E402
from rehabplan.export.ros_bag import TOPICS, RosStream, ros_streams  # noqa: E402
from rehabplan.export.urdf import build_urdf  # noqa: E402
from rehabplan.io.outputs import write_program_outputs  # noqa: E402
from rehabplan.io.program_folder import load_design  # noqa: E402
from rehabplan.model.geometry import lengths_and_moment_arms, path_state  # noqa: E402
from rehabplan.model.reactions import DISTAL_BODIES, pull_directions  # noqa: E402
from rehabplan.robot.physics import PHYSICS_CHUNK  # noqa: E402
from rehabplan.robot.program import export_robot, read_robot_program  # noqa: E402
from rehabplan.robot.resampling import program_samples  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "ros.md"
RATE_HZ = 1000.0
DURATION_S = 60.0
TARGET_S = 5.0
PERIODS_S = {"cycles repeat (T = 6 s)": 6.0, "no sample repeats (T = 6.000123 s)": 6.000123}


def _timed(fn, *args, **kwargs):
    """``fn``'s value, wall-clock seconds and this process's CPU seconds."""
    wall, cpu = time.perf_counter(), time.process_time()
    value = fn(*args, **kwargs)
    return value, (time.perf_counter() - wall, time.process_time() - cpu)


def _design(folder: Path, period_s: float) -> None:
    write_program_outputs(hand_built_program(period_s=period_s), folder, figures=False)


def _per_message(channels, streams) -> bytes:
    """The file written with ``mcap``'s ``Writer``, one ``add_message`` call per message."""
    from mcap.writer import Writer

    buf = io.BytesIO()
    writer = Writer(buf)
    writer.start(profile="ros2", library="bench")
    for c in channels:
        schema = writer.register_schema(c.schema_name, c.schema_encoding, c.schema)
        writer.register_channel(c.topic, c.message_encoding, schema, c.metadata)
    writer.add_metadata("rehabplan", {"bench": "1"})
    rows = sorted(
        (int(s.log_time_ns[k]), i, k) for i, s in enumerate(streams) for k in range(len(s.messages))
    )
    add = writer.add_message
    for stamp, i, k in rows:
        s = streams[i]
        add(s.channel + 1, stamp, s.messages[k], stamp, int(s.sequence[k]))
    writer.finish()
    return buf.getvalue()


def _chunked(channels, streams, compression: str = "zstd") -> bytes:
    buf = io.BytesIO()
    write_mcap(
        buf,
        profile="ros2",
        library="bench",
        channels=channels,
        streams=streams,
        metadata={"rehabplan": {"bench": "1"}},
        compression=compression,
    )
    return buf.getvalue()


def _geometry_times(loaded, samples) -> dict[str, tuple[float, float]]:
    """CPU seconds of the path geometry, compiled and as NumPy formulas, over every sample (in
    the certificate's blocks), and of the whole ``model.analyse``."""
    model, s = loaded.model, loaded.settings
    paths = model.scaled.geometry.paths
    blocks = [slice(k, k + PHYSICS_CHUNK) for k in range(0, samples.time_s.size, PHYSICS_CHUNK)]

    def run(lengths, pull) -> None:
        for rows in blocks:
            q = samples.q[rows]
            pose = model.pose(q)
            state = path_state(paths, pose, q)
            lengths(paths, state, pose)
            pull(paths, state, DISTAL_BODIES["knee"])

    def analyse() -> None:
        for rows in blocks:
            model.analyse(
                samples.q[rows],
                samples.qd[rows],
                samples.qdd[rows],
                coriolis=s.exercise.coriolis,
                axis=s.knee.compression_axis,
            )

    ref = reference_paths
    return {
        "compiled": _timed(run, lengths_and_moment_arms, pull_directions)[1],
        "numpy": _timed(run, ref.lengths_and_moment_arms, ref.pull_directions)[1],
        "analyse": _timed(analyse)[1],
    }


def main() -> None:
    cases = {}
    with tempfile.TemporaryDirectory() as tmp:
        warm = Path(tmp) / "warm"
        _design(warm, 6.0)
        export_robot(load_design(warm), rate_hz=100.0)
        export_ros(load_design(warm))  # loads the compiled kernels from numba's disk cache
        for label, period in PERIODS_S.items():
            folder = Path(tmp) / f"design{len(cases)}"
            _design(folder, period)
            loaded = load_design(folder)
            cycles = math.ceil(DURATION_S / period)
            _, t_robot = _timed(export_robot, loaded, rate_hz=RATE_HZ, cycles=cycles)
            result, t_ros = _timed(export_ros, loaded)
            cases[label] = {
                "samples": result.samples,
                "messages": sum(result.messages.values()),
                "size_mb": (folder / MCAP_FILE).stat().st_size / 1e6,
                "passed": result.certificate.passed,
                "robot": t_robot,
                "ros": t_ros,
            }
        # the second program's (no repeated state) samples and messages; folder, loaded: its
        program = read_robot_program(folder)
        context = Context.build(loaded.model, loaded.settings)
        force = program.base_pose.vectors_to_pelvis(program.force_N)
        samples = program_samples(loaded.plan, context, program.time_s, force)
        geometry = _geometry_times(loaded, samples)
        urdf = build_urdf(loaded.model, program.base_pose)
        stream = RosStream(
            program.time_s,
            samples.q,
            samples.qd,
            program.position_m,
            {"/rehabplan/foot_wrench": program.force_N},
            {"/rehabplan/knee_shear": np.zeros(program.time_s.size)},
            {},
        )
        (channels, streams), t_encode = _timed(ros_streams, stream, urdf, TOPICS, MCAP_FILE)
        chunked, t_chunked = _timed(_chunked, channels, streams)
        reference, t_reference = _timed(_per_message, channels, streams)
        compressions = {c: _timed(_chunked, channels, streams, c) for c in ("zstd", "lz4", "")}
    messages = sum(len(s.messages) for s in streams)
    zstd_extra = compressions["zstd"][1][1] - compressions["lz4"][1][1]
    zstd_share = len(compressions["zstd"][0]) / len(compressions["lz4"][0])
    n = samples.time_s.size
    lines = [
        "# `export ros`: a 60 s program at 1 kHz",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores shared with other jobs (one run; "
        "wall-clock times vary with the load, CPU times are this process's), "
        f"Python {platform.python_version()}, NumPy {np.__version__}. Programs: the tests' "
        f"hand-built motion for the standard adult, {DURATION_S:g} s at {RATE_HZ:g} Hz; numba "
        "kernels from the disk cache.",
        "",
        "| program | samples | messages | program.mcap | baseline: `export robot`, wall / CPU (s) "
        "| `export ros`, wall / CPU (s) | CPU µs per sample |",
        "|---|---:|---:|---:|---:|---:|---:|",
        *(
            f"| {label} | {c['samples']} | {c['messages']} | {c['size_mb']:.1f} MB "
            f"| {c['robot'][0]:.2f} / {c['robot'][1]:.2f} | {c['ros'][0]:.2f} / {c['ros'][1]:.2f} "
            f"| {1e6 * c['ros'][1] / c['samples']:.0f} |"
            for label, c in cases.items()
        ),
        "",
        f"Target: the export under {TARGET_S:g} s. "
        + " ".join(
            f"{label[0].upper() + label[1:]}: {c['ros'][1]:.2f} s of CPU, "
            f"{'within' if c['ros'][1] < TARGET_S else 'over'} the target "
            f"(certificate passed = {c['passed']})."
            for label, c in cases.items()
        )
        + " `export ros` reads the program back, checks its SHA-256s, re-certifies it (the "
        "physics: inverse dynamics, muscle force distribution, knee load at every distinct "
        "state) and writes the URDF and the MCAP file.",
        "",
        f"Parts, on the second program ({n} samples, every state distinct), CPU seconds:",
        "",
        "| step | new | baseline in the same run | baseline |",
        "|---|---:|---:|---|",
        f"| muscle-path geometry (poses, path points, lengths and moment arms, knee pull) of {n} states "
        f"| {geometry['compiled'][1]:.2f} | {geometry['numpy'][1]:.2f} | the NumPy formulas "
        "(`tests/reference_paths.py`) |",
        f"| `model.analyse` of {n} states, blocks of {PHYSICS_CHUNK} | {geometry['analyse'][1]:.2f} "
        "| | |",
        f"| CDR encoding of {messages} messages (`ros_streams`) | {t_encode[1]:.2f} | | |",
        f"| MCAP writing of {messages} messages (zstd chunks of 1 MiB) | {t_chunked[1]:.2f} "
        f"| {t_reference[1]:.2f} | `mcap`'s `Writer`, one `add_message` per message "
        f"({1e6 * t_reference[1] / messages:.1f} µs a message) |",
        "",
        f"The two MCAP files are identical byte for byte: {chunked == reference}.",
        "",
        "Chunk compression (the chunk writer, same messages): "
        + ", ".join(
            f"{c or 'none'} {t[1]:.2f} s CPU, {len(data) / 1e6:.1f} MB"
            for c, (data, t) in compressions.items()
        )
        + f". zstd (`mcap`'s default, level 3) is kept: {zstd_extra:+.2f} s of CPU against lz4 "
        f"for a file {zstd_share:.0%} of lz4's.",
        "",
    ]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines), encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
