"""Record real static-optimisation frames from a design search of the standard adult.

Runs the paper's GA design of the standard adult (175 cm, 70 kg, male, paper settings) with
every solver call of the force design recorded, and keeps a uniform random sample of the
frames the solver was given (moment arms with the reserve actuators, torques, force bounds):
the frames a search really produces, many of them driven to the edge of feasibility by the
force design.  Writes a compressed ``.npz`` of N frames in the order of a random permutation:
``torques`` (N, 7) N*m, ``least_squares`` (N,) (how the search called the solver) and
``posture`` (N,) an index into the U distinct postures (the force design re-solves a motion
frame under several robot forces: same moment arms and bounds, other torques), which hold the
muscles' ``moment_arms`` (U, 7, M) m and ``f_min``, ``f_max`` (U, M) N; the reserves'
``reserve_arms`` (7, R) m and ``reserve_max`` (R,) N*m; ``pcsa`` (M + R,) m^2 and ``groups``
(M + R,).

Storage: moment arms and bounds as float32 (they are inputs; a rounded frame is as real a
problem as the original); ``search_frames`` in ``benchmarks/bench_distribution.py`` expands them
back to float64 frames with the reserves appended.

Usage::

    python scripts/record_search_frames.py --out benchmarks/data/search_frames.npz \
        [--frames 12000] [--generations 8] [--seed 0]
"""

from __future__ import annotations

import argparse
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import rehabplan as rp  # noqa: E402
import rehabplan.robot.force_design as force_design  # noqa: E402
from rehabplan.designer import design  # noqa: E402
from rehabplan.muscles.reserves import RESERVE_AREA_M2_PER_N_M  # noqa: E402
from rehabplan.settings import GASettings, Settings  # noqa: E402


class Recorder:
    """Wraps ``distribute_forces`` and keeps every call's frames (a per-call random subset
    when the calls hold far more than wanted, so memory stays bounded)."""

    def __init__(self, keep: float, rng: np.random.Generator) -> None:
        self.keep = keep
        self.rng = rng
        self.parts: list[dict[str, np.ndarray]] = []
        self.pcsa: np.ndarray | None = None
        self.groups: np.ndarray | None = None
        self.seen = 0
        self.solve = force_design.distribute_forces

    def __call__(self, arms, torques, pcsa, f_min, f_max, **kwargs):  # type: ignore[no-untyped-def]
        n = arms.shape[0]
        self.seen += n
        rows = np.flatnonzero(self.rng.random(n) < self.keep)
        if rows.size:
            self.pcsa, self.groups = np.asarray(pcsa), np.asarray(kwargs.get("groups"))
            self.parts.append(
                {
                    "moment_arms": np.asarray(arms)[rows].astype(np.float32),
                    "torques": np.asarray(torques)[rows],
                    "f_min": np.broadcast_to(f_min, (n, pcsa.size))[rows].astype(np.float32),
                    "f_max": np.broadcast_to(f_max, (n, pcsa.size))[rows].astype(np.float32),
                    "least_squares": np.full(rows.size, kwargs.get("least_squares", True)),
                }
            )
        return self.solve(arms, torques, pcsa, f_min, f_max, **kwargs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--frames", type=int, default=10000, help="frames to keep")
    parser.add_argument("--generations", type=int, default=8, help="GA generation cap")
    parser.add_argument("--keep", type=float, default=0.2, help="fraction of frames recorded")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    recorder = Recorder(args.keep, rng)
    force_design.distribute_forces = recorder  # type: ignore[assignment]
    settings = Settings().model_copy(update={"ga": GASettings(max_generations=args.generations)})
    design(rp.Patient(1.75, 70.0), settings, seed=args.seed)
    force_design.distribute_forces = recorder.solve
    data = {key: np.concatenate([p[key] for p in recorder.parts]) for key in recorder.parts[0]}
    total = data["torques"].shape[0]
    if total < args.frames:
        raise SystemExit(
            f"only {total} frames recorded of {recorder.seen} solved; raise --keep or --generations"
        )
    order = rng.permutation(total)[: args.frames]
    data = {key: value[order] for key, value in data.items()}
    assert recorder.pcsa is not None
    m = int(np.sum(recorder.pcsa != RESERVE_AREA_M2_PER_N_M))  # reserves come last
    posture_data = np.concatenate(
        [
            data["moment_arms"][:, :, :m].reshape(args.frames, -1),
            data["f_min"][:, :m],
            data["f_max"][:, :m],
        ],
        axis=1,
    )
    _, first, posture = np.unique(posture_data, axis=0, return_index=True, return_inverse=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        args.out,
        torques=data["torques"],
        least_squares=data["least_squares"],
        posture=posture.ravel().astype(np.int32),
        moment_arms=data["moment_arms"][first, :, :m],
        f_min=data["f_min"][first, :m],
        f_max=data["f_max"][first, :m],
        reserve_arms=data["moment_arms"][0, :, m:].astype(np.float64),
        reserve_max=data["f_max"][0, m:].astype(np.float64),
        pcsa=recorder.pcsa,
        groups=recorder.groups,
        solved=np.array(recorder.seen),
    )
    print(
        f"{args.out}: {args.frames} of {recorder.seen} solved frames ({first.size} postures), "
        f"{args.out.stat().st_size} bytes"
    )


if __name__ == "__main__":
    main()
