"""Frozen, validated settings of a design run, and their TOML loader.  No physics here.

Every record forbids unknown keys (a misspelt option is an error, not a silent default) and
checks its ranges; :func:`load_settings` turns any problem into a
:class:`~rehabplan.errors.ConfigError` that names the field by its dotted path.  Angles are in
degrees and accelerations in deg/s² at this edge, as a clinician writes them; the ``*_rad``
properties convert them once for the physics.

The defaults are the paper's (Pei et al. 2011, Table I and section V.A) where it gives one.
Table I writes the hip range as −90…0°, hip flexion being negative in the paper's convention;
rehabplan's ``hip_flexion`` is positive in flexion, so the same range reads 0…90° here
(:data:`PAPER_SIGN` is the one place this mapping lives).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import ErrorDetails

from rehabplan.config import CompressionAxis
from rehabplan.errors import ConfigError
from rehabplan.model.schema import DOF_NAMES, N_DOF
from rehabplan.muscles.recruitment import Recruitment
from rehabplan.units import DEG

PAPER_SIGN = {"hip_flexion": -1.0, "knee_flexion": 1.0}
"""Sign of the paper's Table I angle relative to rehabplan's DOF (hip: paper negative = flexion)."""

QUADRICEPS = ("rect_fem", "vas_med", "vas_int", "vas_lat")
"""The paper's target muscles: rectus femoris and the vasti."""

Finite = Annotated[float, Field(allow_inf_nan=False)]
Range = tuple[Finite, Finite]


class Record(BaseModel):
    """Base of every settings record: immutable, unknown keys rejected."""

    model_config = ConfigDict(frozen=True, extra="forbid")


def _ordered(name: str, value: Range) -> Range:
    if not value[0] < value[1]:
        raise ValueError(f"{name} must be [low, high] with low < high, got {list(value)}")
    return value


class ExerciseSettings(Record):
    """What is exercised and how the plan is sampled and scored."""

    joints: tuple[str, ...] = Field(("hip_flexion", "knee_flexion"), min_length=1, max_length=N_DOF)
    """Exercised DOFs (the paper's m = 2: hip and knee flexion)."""
    posture_deg: dict[str, Finite] = Field(default_factory=dict)
    """Start angle of each exercised DOF and held angle of every other DOF (deg, default 0)."""
    samples_per_cycle: int = Field(200, ge=32, le=4096)
    """Time samples per cycle for the dynamics and indices of the chosen program."""
    search_samples_per_cycle: Annotated[int, Field(ge=16, le=4096)] | Literal["auto"] = "auto"
    """Time samples per cycle while searching; the chosen plan is then re-evaluated (and its
    force redesigned) at ``samples_per_cycle``, and only a plan feasible there is accepted.
    ``"auto"`` chooses the coarsest grid that judges probe plans as the program's grid does
    (:mod:`rehabplan.search_grid`)."""
    search_grid_tolerance: Finite = Field(0.01, gt=0.0, lt=1.0)
    """With ``search_samples_per_cycle = "auto"``: bound on :data:`~rehabplan.search_grid.SAFETY`
    times the largest relative E error of a probe plan on the search grid against the program's
    grid (relative to ``max(|E|, half the best probe's E)``)."""
    session_s: Finite = Field(60.0, gt=0.0, le=3600.0)
    """Fixed session length (s) over which the indices are accumulated."""
    target_muscles: tuple[str, ...] = Field(QUADRICEPS, min_length=1)
    """Actuators whose loading E_f and E_m measure."""
    coriolis: bool = True
    """Full dynamics (True) or the paper's simplification without velocity-product terms."""

    @field_validator("joints")
    @classmethod
    def _known_joints(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [j for j in value if j not in DOF_NAMES]
        if unknown or len(set(value)) != len(value):
            raise ValueError(
                f"must be distinct DOF names from {list(DOF_NAMES)}, got {list(value)}"
            )
        return tuple(j for j in DOF_NAMES if j in value)

    @field_validator("posture_deg")
    @classmethod
    def _known_posture(cls, value: dict[str, float]) -> dict[str, float]:
        unknown = [j for j in value if j not in DOF_NAMES]
        if unknown:
            raise ValueError(f"unknown DOF {unknown[0]!r}; expected names from {list(DOF_NAMES)}")
        return value

    def posture_rad(self) -> tuple[float, ...]:
        """Start/held angle of every DOF in DOF order (rad)."""
        return tuple(self.posture_deg.get(name, 0.0) * DEG for name in DOF_NAMES)


class LimitSettings(Record):
    """Constraints every sample of a plan must satisfy (paper Table I)."""

    rom_deg: dict[str, Range] = Field(
        default_factory=lambda: {"hip_flexion": (0.0, 90.0), "knee_flexion": (0.0, 130.0)}
    )
    """Allowed range of exercised DOFs (deg, rehabplan sign); a DOF not listed keeps the
    model's anatomical range.  The effective range is the intersection with the model's."""
    max_speed_deg_s: Finite = Field(180.0, gt=0.0, le=720.0)
    """Maximum |joint angular velocity| (deg/s)."""
    max_period_s: Finite = Field(10.0, gt=0.0, le=60.0)
    """Longest allowed cycle period T (s); T > 0 always."""
    knee_shear_N: Finite = Field(25.0, gt=0.0, le=2000.0)
    """Maximum tibiofemoral shear ‖F_τ‖ (N)."""

    @field_validator("rom_deg")
    @classmethod
    def _rom(cls, value: dict[str, Range]) -> dict[str, Range]:
        for name, rng in value.items():
            if name not in DOF_NAMES:
                raise ValueError(f"unknown DOF {name!r}; expected names from {list(DOF_NAMES)}")
            _ordered(name, rng)
        return value


class IndexSettings(Record):
    """Weights of E = E_f − k1·E_θ − k2·E_τ (paper eq. 11).

    Defaults: chosen so that for the standard adult's straight-leg raise each penalty is
    10 % of E_f (E_f = 15,036 N·s, E_θ = 219 rad²/s⁵, E_τ = 6,109 N²·m²/s over a 60 s
    session), i.e. k1 = 0.1·E_f/E_θ ≈ 7 and k2 = 0.1·E_f/E_τ ≈ 0.25: smoothness and torque
    rate weigh as much as a tenth of the muscle loading of the reference exercise
    (docs/method.md).
    """

    k1: Finite = Field(7.0, ge=0.0)
    """Weight of the jerk index E_θ (N·s per rad²/s⁵)."""
    k2: Finite = Field(0.25, ge=0.0)
    """Weight of the torque-rate index E_τ (N·s per N²·m²/s)."""


class SearchSpace(Record):
    """Bounds of the searched plan parameters."""

    period_s: Range = (1.0, 10.0)
    """Cycle period T (s); capped by ``limits.max_period_s``."""
    turn_fraction: Range = (0.2, 0.8)
    """Turning time of each joint as a fraction of T, t_i1 / T (keeps 0 < t_i1 < T)."""
    max_acceleration_share: Finite = Field(5.0, gt=0.0, le=5.0)
    """Largest share c of the natural acceleration A/D² searched for d_i1 = c1·A/D² and
    d_i2 = −c2·A/D² (signs follow the motion; c ≤ 5 keeps the path inside [g, α];
    docs/method.md)."""
    min_amplitude_deg: Finite = Field(10.0, ge=0.0, le=90.0)
    """Smallest motion of an exercised joint that starts on a range limit (deg)."""
    force_N: Range = (0.0, 120.0)
    """Magnitude of the robot's initial force F_ext,0 (N)."""
    force_rz_deg: Range = (-180.0, 180.0)
    """Rotation of the base x axis about z giving F_ext,0's direction (deg)."""
    force_ry_deg: Range = (-90.0, 90.0)
    """Then about y (deg)."""

    @model_validator(mode="after")
    def _ranges(self) -> SearchSpace:
        for name in ("period_s", "turn_fraction", "force_N", "force_rz_deg", "force_ry_deg"):
            _ordered(name, getattr(self, name))
        if not (0.0 < self.turn_fraction[0] and self.turn_fraction[1] < 1.0):
            raise ValueError("turn_fraction must lie inside (0, 1)")
        if self.period_s[0] <= 0.0 or self.force_N[0] < 0.0:
            raise ValueError("period_s must be positive and force_N non-negative")
        return self


class RobotSettings(Record):
    """The robot's limits and the force-design loop."""

    max_force_N: Finite = Field(200.0, gt=0.0, le=2000.0)
    """Largest force the robot may apply to the foot (N)."""
    shear_margin_N: Finite = Field(0.5, ge=0.0)
    """Design target below the shear limit, so that resampling keeps the limit (N)."""
    online_margin_N: Finite = Field(2.0, ge=0.0)
    """Further room below the shear limit that the design keeps for the online corrector (N):
    the program's force aims at ``knee_shear_N − shear_margin_N − online_margin_N``, so that a
    perturbation can be corrected without leaving the limit."""
    torque_margin_N_m: Finite = Field(0.0, ge=0.0, le=20.0)
    """Extra muscle torque of the patient at the exercised DOFs (Euclidean norm, N·m) that the
    designed force is robust to at first order: each frame aims at that target minus the
    shear's rise under the worst such torque (:mod:`rehabplan.robot.torque_margin`); 0 is off
    (0.3 N·m measured on the demo and not adopted, docs/method.md §17)."""
    max_update_steps: int = Field(10, ge=1, le=1000)
    """Eq. 7 update steps before the exact fallback takes over."""
    max_exact_steps: int = Field(10, ge=1, le=1000)
    """Steps of the exact (Newton) fallback before a frame is declared infeasible."""


class MuscleSettings(Record):
    """The static optimisation."""

    excitation_groups: bool = True
    """Actuators of one excitation group share their activation (paper section II)."""
    reserve_dofs: tuple[str, ...] = ("ankle_inversion", "ankle_internal_rotation")
    """Held DOFs given a reserve torque: the 27-actuator set cannot balance the foot's
    secondary rotations at every posture on its own (docs/method.md); the reserve stands for
    ligaments and is reported per frame.  Exercised DOFs may not have one."""
    reserve_max_N_m: Finite = Field(10.0, ge=0.0, le=100.0)
    """Bound on each reserve torque (N·m)."""
    recruitment: Recruitment = Recruitment.PAPER
    """Recruitment model (:mod:`rehabplan.muscles.recruitment`): ``"paper"`` (min Σ(f/PCSA)³ within
    the Hill bounds), ``"co_contraction"`` (the knee's extensors and flexors held at least at
    ``co_contraction_activation``) or ``"emg_bounds"`` (per-actuator activation floors from
    ``min_activation``).  All keep the paper's criterion and raise lower force bounds only."""
    co_contraction_activation: Finite = Field(0.05, ge=0.0, le=0.5)
    """Activation floor of the knee co-contraction model (0–0.5, fraction of full activation)."""
    min_activation: dict[str, Annotated[float, Field(ge=0.0, le=0.5, allow_inf_nan=False)]] = Field(
        default_factory=dict
    )
    """Actuator name → activation floor for ``recruitment = "emg_bounds"`` (0–0.5): EMG as a
    fraction of a maximal voluntary contraction.  Actuators of one excitation group take one
    value; names are checked against the model."""

    @model_validator(mode="after")
    def _floors_used(self) -> MuscleSettings:
        if self.min_activation and self.recruitment is not Recruitment.EMG_BOUNDS:
            raise ValueError(
                'min_activation is only read with recruitment = "emg_bounds" '
                f"(recruitment is {self.recruitment.value!r})"
            )
        if (
            self.recruitment is not Recruitment.CO_CONTRACTION
            and self.co_contraction_activation
            != type(self).model_fields["co_contraction_activation"].default
        ):
            raise ValueError(
                'co_contraction_activation is only read with recruitment = "co_contraction" '
                f"(recruitment is {self.recruitment.value!r})"
            )
        if self.recruitment is Recruitment.EMG_BOUNDS and not self.min_activation:
            raise ValueError('recruitment = "emg_bounds" needs a non-empty min_activation table')
        return self

    @field_validator("reserve_dofs")
    @classmethod
    def _known(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [j for j in value if j not in DOF_NAMES]
        if unknown:
            raise ValueError(f"unknown DOF {unknown[0]!r}; expected names from {list(DOF_NAMES)}")
        return value


class KneeSettings(Record):
    """How the knee's reaction is split."""

    compression_axis: CompressionAxis = CompressionAxis.LONG_AXIS


GA_RANGES: dict[str, tuple[float, float]] = {
    "population_size": (4, 10_000),
    "crossover_fraction": (0.0, 1.0),
    "mutation_rate": (0.0, 0.5),
    "selection_threshold": (0.0, 1.0),
    "bits_per_parameter": (2, 20),
}
"""Closed range of each setting of the genetic algorithm: the one table both
:class:`GASettings` and :class:`~rehabplan.search.ga.GeneticAlgorithm` check."""


def _ga_field(name: str, default: float) -> Any:
    low, high = GA_RANGES[name]
    return Field(default, ge=low, le=high)


class GASettings(Record):
    """The paper's genetic algorithm (section V.A): the one place of its values, which are
    also the defaults of :class:`~rehabplan.search.ga.GeneticAlgorithm`."""

    population_size: int = _ga_field("population_size", 100)
    crossover_fraction: Finite = _ga_field("crossover_fraction", 0.25)
    mutation_rate: Finite = _ga_field("mutation_rate", 0.01)
    selection_threshold: Finite = _ga_field("selection_threshold", 0.05)
    stall_generations: int = Field(5, ge=1, le=1000)
    bits_per_parameter: int = _ga_field("bits_per_parameter", 7)
    max_generations: int = Field(200, ge=1, le=100000)


class CMAESSettings(Record):
    """CMA-ES, the optimiser offered beside the GA."""

    sigma0: Finite = Field(0.3, gt=0.0, le=1.0)
    population_size: int | None = Field(None, ge=4, le=10000)
    max_generations: int = Field(1000, ge=1, le=100000)
    """Generation cap, a safety beside the evaluation budget (which normally stops the search)."""
    initial_samples: int = Field(1000, ge=0, le=100000)
    """Uniform plans evaluated before each run, which starts from their best (0: one random
    start point); the feasible region is small, so a single random start is mostly outside, and
    the run's motion is the program's (its basin of the initial force follows): 1,000 rather
    than 100 raised the standard adult's worst seed of 0–4 from 32,094 to 33,286 N·s
    (``benchmarks/results/design.md``, issue 13)."""
    restarts: int = Field(9, ge=0, le=100)
    """IPOP restarts after a run converges (each from a fresh random start, population x2)."""
    max_evaluations: int = Field(3000, ge=1, le=10_000_000)
    """Evaluation budget of the whole search, the initial samples and restarts included (2,000
    for CMA-ES after the 1,000 initial samples, the GA's typical budget)."""
    run_tolerance: Finite = Field(1e-3, gt=0.0, lt=1.0)
    """A run ends (and a restart begins) once its steps are below this share of each range."""
    restart_gain: Finite = Field(1e-3, ge=0.0, le=1.0)
    """The search stops (converged) after a restart that improved the best E by less than this
    share; 0 runs every restart the budget allows."""
    polish: bool = True
    """Polish the best plan by compass search on the program's grid after the search."""
    polish_finalists: int = Field(1, ge=1, le=100)
    """Densely feasible plans polished, best first; the best polished one is kept."""
    polish_radius: Finite = Field(0.05, gt=0.0, le=1.0)
    """First trust-region radius of the COBYQA polish on the constraint margins, as a share of
    each parameter's range."""
    polish_min_radius: Finite = Field(1e-3, gt=0.0, le=1.0)
    """The COBYQA polish stops (converged) once its radius is below this share of the range."""
    polish_ridge_max_evaluations: int = Field(300, ge=1, le=1_000_000)
    """Evaluation budget of the COBYQA polish of one plan (on the program's grid)."""
    polish_step: Finite = Field(0.02, gt=0.0, le=1.0)
    """First step of the compass polish that follows COBYQA, as a share of each parameter's
    range."""
    polish_min_step: Finite = Field(0.0025, gt=0.0, le=1.0)
    """The polish stops (converged) once its step is below this share of the range."""
    polish_max_evaluations: int = Field(300, ge=1, le=1_000_000)
    """Evaluation budget of the polish (on the program's grid)."""
    force_restarts: int = Field(4, ge=0, le=20)
    """Restarts of the polish over the initial force after it (0: none): each scans the
    initial forces of ``force_scan`` for the best plan's motion and polishes the scan's best
    feasible plan; they stop at the first that improves E by less than 0.1 %."""
    force_scan: tuple[int, int, int] = (8, 16, 9)
    """Levels of the restart's scan: magnitudes, angles about z and angles about y of the
    initial force, each at the centres of as many equal cells of its search range."""
    force_scan_starts: int = Field(1, ge=1, le=64)
    """Scanned plans each restart polishes: the best feasible one of each force magnitude,
    best first (the best polished one is kept)."""
    motion_scan: tuple[str, ...] = ("alpha_hip_flexion_rad",)
    """Motion parameters the motion stage scans after the restarts over the force, one after
    the other (names of the plan space; a name the exercise's plan space lacks is skipped): the
    seeds' programs differ in the motion, mostly the hip's amplitude, where a local polish
    cannot follow because the feasible force moves with it (issue 13)."""
    motion_scan_levels: int = Field(0, ge=0, le=256)
    """Levels of each motion parameter scanned, at the centres of as many equal cells of its
    search range, each with the force re-scanned near the best plan's (0, the default: no
    motion stage; 24 measured: median E +1.3 % on the standard adult's seeds 0-4 for 1.8x the
    CPU, the seeds' spread unchanged)."""
    motion_scan_force: tuple[int, int, int] = (5, 7, 5)
    """Levels of the force scanned at each motion level: magnitudes (×0.6 to ×1.4 of the best
    plan's), angles about z (±30°) and about y (±40°) around the best plan's force."""
    motion_scan_starts: int = Field(3, ge=1, le=256)
    """Levels of each motion parameter whose best scanned plan is polished, best first (the
    best polished plan is kept): the best scanned level is often not the best polished one."""
    motion_scan_rounds: int = Field(1, ge=1, le=10)
    """Passes of the motion stage over its parameters; a pass that raises E by less than
    0.1 % ends the stage (the stopping rule's evidence that the motion has settled)."""

    @model_validator(mode="after")
    def _polish_steps(self) -> CMAESSettings:
        if self.polish_min_step > self.polish_step:
            raise ValueError("polish_min_step must not exceed polish_step")
        if self.polish_min_radius > self.polish_radius:
            raise ValueError("polish_min_radius must not exceed polish_radius")
        if not all(1 <= levels <= 64 for levels in self.force_scan):
            raise ValueError("force_scan levels must each be in [1, 64]")
        if not all(1 <= levels <= 64 for levels in self.motion_scan_force):
            raise ValueError("motion_scan_force levels must each be in [1, 64]")
        return self


class ConventionalSettings(Record):
    """The straight-leg raise a physiotherapist would use (paper section V.C)."""

    period_s: Finite = Field(4.0, gt=0.0, le=60.0)
    """One lift and lowering (s)."""
    crook_knee_flexion_deg: Finite = Field(90.0, gt=0.0, lt=150.0)
    """Knee flexion of the resting leg in crook lying; its hip flexion (foot flat on the bed)
    sets the lift's top, where both femurs are at the same height."""


class UncertaintySettings(Record):
    """Scale of each parameter group's spread in ``model/data/uncertainty.toml`` (1 = as
    published, 0 = switched off; dimensionless) and the sensitivity design."""

    segment_inertia: Finite = Field(1.0, ge=0.0, le=10.0)
    muscle_strength: Finite = Field(1.0, ge=0.0, le=10.0)
    moment_arms: Finite = Field(1.0, ge=0.0, le=10.0)
    patellar_tendon: Finite = Field(1.0, ge=0.0, le=10.0)
    passive_stiffness: Finite = Field(1.0, ge=0.0, le=10.0)
    sensitivity_trajectories: int = Field(8, ge=2, le=1000)
    """Morris trajectories r of the sensitivity analysis (r · (groups + 1) model evaluations)."""


class RobustSettings(Record):
    """Robust design (:mod:`rehabplan.uncertainty.robust`): the knee-shear constraint held on
    sampled patient models drawn from the ``[uncertainty]`` spreads."""

    scenarios: int = Field(0, ge=0, le=1000)
    """Sampled models K every feasible plan is also played on (0: nominal design only)."""
    quantile: Finite | None = Field(None, gt=0.0, lt=1.0)
    """Share of the K scenarios that must keep the limits, ``ceil(quantile · K)`` of them, in
    (0, 1); unset: all K."""
    margin_N: Finite = Field(0.0, ge=0.0)
    """Room below the knee-shear limit that the required scenarios must also keep (N): their
    peak shear must stay under ``knee_shear_N − margin_N``.  K scenarios bound a new patient's
    exceedance only by about 1/(K + 1) when the worst sits at the limit; the margin buys the
    rest (docs/method.md §21)."""
    kappa: Finite | None = Field(None, ge=0.0, le=10.0)
    """Constrain the scenarios together instead of one by one: at every frame the mean of their
    knee shear plus ``kappa`` standard deviations must keep ``knee_shear_N − margin_N`` (every
    scenario must still balance the torques); needs scenarios ≥ 2, excludes quantile.  Unset:
    each required scenario's own shear is constrained (docs/method.md §21)."""
    force_design: Literal["nominal", "joint"] = "nominal"
    """How the robot force of a plan is designed: ``"nominal"`` on the nominal model only (the
    scenarios just check it), ``"joint"`` for the nominal model and the required scenarios at
    once (:mod:`rehabplan.robot.robust_force_design`, docs/method.md §21)."""

    @model_validator(mode="after")
    def _quantile_needs_scenarios(self) -> RobustSettings:
        if self.quantile is not None and self.scenarios == 0:
            raise ValueError("quantile needs scenarios ≥ 1")
        if self.force_design == "joint" and self.scenarios == 0:
            raise ValueError("force_design = 'joint' needs scenarios ≥ 1")
        if self.margin_N > 0.0 and self.scenarios == 0:
            raise ValueError("margin_N needs scenarios ≥ 1")
        if self.kappa is not None and self.scenarios < 2:
            raise ValueError("kappa needs scenarios ≥ 2 (a standard deviation)")
        if self.kappa is not None and self.quantile is not None:
            raise ValueError("kappa and quantile exclude each other (kappa constrains all K)")
        return self


class Settings(Record):
    """Every setting of a design run."""

    exercise: ExerciseSettings = ExerciseSettings()
    limits: LimitSettings = LimitSettings()
    indices: IndexSettings = IndexSettings()
    search: SearchSpace = SearchSpace()
    robot: RobotSettings = RobotSettings()
    muscles: MuscleSettings = MuscleSettings()
    knee: KneeSettings = KneeSettings()
    ga: GASettings = GASettings()
    cmaes: CMAESSettings = CMAESSettings()
    conventional: ConventionalSettings = ConventionalSettings()
    uncertainty: UncertaintySettings = UncertaintySettings()
    robust: RobustSettings = RobustSettings()

    @model_validator(mode="after")
    def _reserves_not_exercised(self) -> Settings:
        both = set(self.muscles.reserve_dofs) & set(self.exercise.joints)
        if both:
            raise ValueError(
                f"muscles.reserve_dofs: {sorted(both)[0]!r} is exercised; a reserve may only hold a non-exercised DOF"
            )
        if self.robust.margin_N >= self.limits.knee_shear_N:
            raise ValueError(
                f"robust.margin_N: must stay below limits.knee_shear_N = {self.limits.knee_shear_N:g} N"
            )
        margin = self.robot.shear_margin_N + self.robot.online_margin_N
        if margin >= self.limits.knee_shear_N:
            raise ValueError(
                f"robot.online_margin_N: with shear_margin_N it must stay below limits.knee_shear_N = {self.limits.knee_shear_N:g} N"
            )
        return self

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values."""
        return self.model_dump(mode="json")


def _field_path(error: ErrorDetails) -> str:
    return ".".join(str(part) for part in error["loc"]) or "settings"


def settings_from_dict(values: dict[str, Any]) -> Settings:
    """Validate a nested mapping (as read from TOML) into :class:`Settings`.

    Raises
    ------
    ConfigError
        Naming the first offending field by its dotted path and what it accepts.
    """
    try:
        return Settings.model_validate(values)
    except ValidationError as exc:
        first = exc.errors()[0]
        message = first["msg"].removeprefix("Value error, ")
        value = first.get("input")
        shown = "" if isinstance(value, dict) else f" (got {value!r})"
        raise ConfigError(f"settings: {_field_path(first)}: {message}{shown}") from None


def read_settings_file(path: str | Path) -> dict[str, Any]:
    """The raw nested mapping of a settings TOML file (not yet validated)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"settings: file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"settings: {path} is not valid TOML: {exc}") from None


def load_settings(path: str | Path) -> Settings:
    """Read a settings TOML file; missing sections and keys take their defaults."""
    return settings_from_dict(read_settings_file(path))


def paper_angle_to_rad(dof: str, paper_deg: float) -> float:
    """An angle of the paper's Table I (deg, paper sign) as rehabplan's DOF angle (rad)."""
    return PAPER_SIGN[dof] * paper_deg * DEG
