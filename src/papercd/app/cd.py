"""``papercd cd``: the TOML configuration of a CD simulation, the objects it builds, and its runner.

:class:`CDConfig` is the schema (every table optional; ``examples/cd_pilot_64.toml``),
:func:`build_cd` builds the process, gauge, separator, disturbance, limits and
controller of a configuration, and :func:`run_cd_config` runs the open and the
closed loop and writes the figures, tables and summary of ``papercd cd CONFIG.toml --out DIR``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, Field, model_validator
from pydantic_core import PydanticCustomError

from ..plant.cd import CDDisturbance, CDProcess
from ..plant.scanner import MDCDSeparator, ScanningGauge
from ..sim.cd_sim import GRADE_BASIS_WEIGHT, cd_metrics, simulate_cd
from ._schema import (NonNegReal, NonZeroReal, PosReal, Real, Seed, Table, check_number, field_error, integer,
                      number, show, validate)
from .config import SpeedProfile, Speed

__all__ = ["CDConfig", "CDSetup", "ControllerModelConfig", "build_cd", "run_cd_config", "run_cd", "assess_cd",
           "disturbance_profiles"]


_PAD = Literal["none", "mean", "linear", "reflection"]
_Fraction = number(gt=0.0, le=1.0)


class MachineConfig(Table):
    """``[machine]``: beam, sheet and edges."""

    n_zones: integer(ge=1, le=300) = 64
    """[-] Actuator zones N (dilution valves across the headbox)."""
    zone_width_mm: PosReal = 70.0
    """[mm] Actuator spacing at the headbox."""
    n_bins: integer(ge=1, le=2000) = 400
    """[-] Measurement bins M across the scanned sheet."""
    sheet_width_mm: PosReal | None = None
    """[mm] Scanned (dry) sheet width; none: 96 % of the actuated span (4 % mean shrinkage)."""
    low_offset_mm: NonNegReal = 0.0
    """[mm] Actuated width beyond the low sheet edge (edge zones land partly off the sheet)."""
    high_offset_mm: NonNegReal = 0.0
    """[mm] Actuated width beyond the high sheet edge."""
    edge_shrinkage_ratio: number(ge=1.0) = 1.0
    """[-] Local shrinkage at the edges over that at the centre (quadratic profile; 1: uniform)."""
    padding: _PAD = "none"
    """[-] Edge behaviour of the true process: `none` cuts an edge zone's response at the sheet edge; the others
    continue the beam with virtual zones."""
    model_padding: _PAD | None = None
    """[-] Edge padding of the controller's model; none: `padding`."""
    grade_basis_weight: PosReal = GRADE_BASIS_WEIGHT
    """[g/m^2] Basis weight of the grade, the reference of 2-sigma in %."""


class ResponseConfig(Table):
    """``[response]``: Gorinevsky shape (width in actuator spacings)."""

    width: PosReal = 2.2
    """[actuator spacings] Width w of Gorinevsky's response shape at the scanner (typical 2-2.6)."""
    attenuation: NonNegReal = 7.0
    """[-] Attenuation a of the shape (typical 7)."""
    divergence: number(ge=0.0, lt=0.5) = 0.15
    """[-] Divergence d of the shape (typical 0.15)."""


class DynamicsConfig(Table):
    """``[dynamics]``: the FOPDT shared by all zones (default: the paper's), and the machine speed."""

    gain: NonZeroReal = 1.14
    """[g/m^2 per unit of valve opening] Gain K of the FOPDT shared by all zones, carried by each zone's response
    peak."""
    time_constant: PosReal = 2.43
    """[s] Lag T of the zone dynamics."""
    delay: NonNegReal = 8.0
    """[s] Dead time l at nominal machine speed."""
    speed: Speed = 1.0
    """[relative to nominal] Machine speed: a number `> 0` or a `[dynamics.speed]` profile (`times`, `values`); the
    dead time follows transport."""


class MisalignmentConfig(Table):
    """``[misalignment]``: how the true map differs from the controller's."""

    shift_mm: Real = 0.0
    """[mm] The true map is shifted by this much towards the high edge (at the scanner), against the controller's."""
    shrinkage_error: number(gt=-0.5, lt=0.5) = 0.0
    """[fraction] The true mean shrinkage exceeds the controller's by this much (absolute)."""


class ScannerConfig(Table):
    """``[scanner]``: gauge and MD/CD separation."""

    scan_time: PosReal = 20.0
    """[s] Time of one crossing of the sheet (the CD controller's sample time)."""
    noise_std: NonNegReal = 0.0
    """[g/m^2] White measurement noise per bin."""
    bidirectional: bool = False
    """[-] Alternate the scan direction."""
    seed: Seed = 0
    """[-] Seed of the scanner noise."""
    separation: Literal["mean", "trend", "fit"] = "trend"
    """[-] MD/CD separation: `mean` removes each scan's mean, `trend` also its linear MD trend, `fit` a polynomial MD trend in time fitted jointly with a fixed CD profile over the last `fit_scans` scans (each bin at its sample time)."""
    fit_scans: integer(ge=2, le=50) = 3
    """[-] `separation = "fit"`: scans in the least-squares window."""
    fit_degree: integer(ge=1, le=5) = 2
    """[-] `separation = "fit"`: degree of the MD polynomial (at most `fit_scans - 1`)."""
    filter_factor: _Fraction = 0.6
    """[-] Exponential filter across scans, `cd_f += alpha (cd - cd_f)` (1: none)."""


class DisturbanceConfig(Table):
    """``[disturbance]``: CD profile, drift and MD variation (g/m^2)."""

    seed: Seed = 0
    """[-] Seed of every random part."""
    smooth_std: NonNegReal = 0.0
    """[g/m^2] Standard deviation of a smooth random CD profile."""
    smooth_correlation: PosReal = 3.0
    """[actuator spacings] Its correlation length."""
    streaks: integer(ge=0) = 0
    """[-] Number of narrow streaks at random positions."""
    streak_amplitude: NonNegReal = 0.0
    """[g/m^2] Peak of each streak (random sign)."""
    streak_width_mm: PosReal = 15.0
    """[mm] Standard width of a streak."""
    edge_amplitude: Real = 0.0
    """[g/m^2] Edge effect `edge_amplitude exp(-distance / edge_width_mm)` at both edges."""
    edge_width_mm: PosReal = 100.0
    """[mm] Decay length of the edge effect."""
    drift_std: NonNegReal = 0.0
    """[g/m^2] Stationary standard deviation of a slowly drifting CD profile."""
    drift_time_constant: PosReal = 1800.0
    """[s] Time constant of the drift."""
    md_amplitude: NonNegReal = 0.0
    """[g/m^2] Amplitude of a sinusoidal MD variation (uniform across the sheet)."""
    md_period: PosReal = 300.0
    """[s] Its period."""
    md_noise_std: NonNegReal = 0.0
    """[g/m^2] Standard deviation of a filtered-noise MD variation."""
    md_noise_time_constant: PosReal = 60.0
    """[s] Its filter time constant."""


class ControllerModelConfig(Table):
    """``[control.model]``: the controller's own model (an identified one, ``papercd identify-cd``).

    Without it the controller uses the process's nominal map, response and
    dynamics. ``boundaries`` are the ``n_zones + 1`` zone boundaries in bins;
    ``width`` is in actuator spacings of that map. In the file,
    ``[control] model = "cd_model.toml"`` names a file (relative to the
    configuration) whose ``[model]`` table holds these keys.
    """

    gain: NonZeroReal
    """[output per input unit] The zone's peak gain `K` the controller assumes."""
    time_constant: PosReal
    """[s] Its time constant."""
    delay: NonNegReal
    """[s] Its dead time (any value, not a whole number of scans)."""
    width: PosReal
    """[actuator spacings] Response width on the map below."""
    attenuation: NonNegReal
    """[-] Response attenuation."""
    divergence: number(ge=0.0, lt=0.5)
    """[-] Response divergence."""
    boundaries: list[Real] = Field(min_length=2)
    """[bins] The `n_zones + 1` zone boundaries of the controller's map, strictly increasing."""

    @model_validator(mode="after")
    def _check(self) -> "ControllerModelConfig":
        b = self.boundaries
        if any(hi <= lo for lo, hi in zip(b, b[1:])):
            raise field_error("control.model.boundaries", "must be strictly increasing")
        return self


class ControlConfig(Table):
    """``[control]``: which CD controller and how it maps and is tuned.

    ``kind`` is a CD controller kind (:data:`papercd.control.cd.CD_KINDS`); the
    keys below are the options of the built-in kinds, each passed to the kinds
    whose design function takes it. A kind defined later may take further
    options: keys not listed here are checked against its design function
    (the type of the default: a flag, a name, else a number).
    """

    kind: str = "mpadrc"
    """[-] The CD controller kind: `mpadrc` (per-zone M-PADRC), `pi` (per-zone SIMC PI), `qp`
    (steady-state CD-MPC), `mpc` (dynamic CD-MPC, one or several beams), `none` (open loop), or a kind registered
    later."""
    start_scan: integer(ge=0) = 3
    """[scans] Scan at which control starts (`< run.n_scans`)."""
    mapping: Literal["average", "least_squares"] = "average"
    """[-] Bins to zones: `average` (overlap average) or `least_squares` (truncated-SVD estimate)."""
    cutoff: _Fraction = 0.8
    """[fraction of 1 / (2 actuator spacings)] The controllable band kept by the mapping."""
    scan_delay: Literal["uniform", "per_zone"] = "per_zone"
    """[-] Scan-path delay of the zone models: `per_zone` (where in the scan the zone is measured) or `uniform` (half
    a scan)."""
    project_moves: bool = True
    """[-] Keep the requested moves inside the controllable actuator subspace."""
    model: ControllerModelConfig | None = None
    """The controller's own model `[control.model]` (or `model = "FILE"`, the `[model]` table of
    `papercd identify-cd`'s cd_model.toml); none: the process's nominal map, response and dynamics."""
    # M-PADRC: tuned by the procedure unless all five normalised parameters are given
    feedback: Literal["filtered", "weighted"] = "filtered"
    """[-] M-PADRC reading (see controllers.md)."""
    ms_max: number(gt=1.0) = 1.6
    """[-] M-PADRC: peak-sensitivity bound of the robust scan-rate tuning."""
    wc_ts: PosReal | None = None
    """[-] M-PADRC: `wc ts`, given with the other four to skip the tuning; none: tuned."""
    wo_wc: PosReal | None = None
    """[-] M-PADRC: `wo / wc` (explicit tuning)."""
    pm: number(ge=1.0) | None = None
    """[-] M-PADRC: `p_m` (explicit tuning)."""
    tf_ts: NonNegReal | None = None
    """[-] M-PADRC: `T_f / ts` (explicit tuning)."""
    b0_factor: PosReal | None = None
    """[-] M-PADRC: `b0 ts / K_m` (explicit tuning)."""
    # PI
    tau_c: PosReal | None = None
    """[s] PI: SIMC closed-loop time constant; none: the zone model's delay."""
    # steady-state CD-MPC and dynamic CD-MPC
    weight_u: NonNegReal = 1e-3
    """[-] CD-MPC: weight of the actuators' deviation from their reference (dimensionless)."""
    weight_bend: NonNegReal = 1e-2
    """[-] CD-MPC: weight of the actuator profile's bending (dimensionless)."""
    move_filter: _Fraction = 0.5
    """[-] Steady-state CD-MPC (`qp`): move filter `alpha`, applied `u_now + alpha (u* - u_now)`."""
    # dynamic CD-MPC
    horizon: integer(ge=1, le=200) = 4
    """[scans] Dynamic CD-MPC (`mpc`): prediction horizon after the dead time (the QP predicts the scans
    `1 .. n_dead + horizon`)."""
    control_horizon: integer(ge=1, le=200) = 1
    """[scans] Dynamic CD-MPC: planned actuator profiles (`<= horizon`), held after the last."""
    weight_move: NonNegReal = 0.02
    """[-] Dynamic CD-MPC: weight of the actuator moves (dimensionless; the temporal tuning)."""
    formulation: Literal["condensed", "sparse"] = "condensed"
    """[-] Dynamic CD-MPC: QP formulation, `condensed` (the plan's profiles are the variables) or `sparse` (the
    predicted zone outputs kept as variables with equality constraints)."""
    disturbance_model: Literal["step", "kalman"] = "step"
    """[-] Dynamic CD-MPC: the disturbance estimate, `step` (the filtered profile minus the model, held over the
    horizon, as DMC) or `kalman` (a Kalman filter per spatial mode of the drift model below, on the unfiltered
    profile; docs/cd-mpc.md)."""
    drift_std: NonNegReal | None = None
    """[g/m^2] Dynamic CD-MPC, `kalman`: the drift the filter assumes; none: `[disturbance] drift_std`."""
    drift_correlation: PosReal | None = None
    """[actuator spacings] Dynamic CD-MPC, `kalman`: the drift's correlation length; none: `[disturbance]
    smooth_correlation`."""
    drift_time_constant: PosReal | None = None
    """[s] Dynamic CD-MPC, `kalman`: the drift's time constant; none: `[disturbance] drift_time_constant`."""
    model_noise_std: NonNegReal | None = None
    """[g/m^2] Dynamic CD-MPC, `kalman`: the measurement noise per bin the filter assumes; none: `[scanner]
    noise_std`."""
    # two-dimensional robustness: the analysis of every run, and the robust tuning
    tuning: Literal["design", "robust"] = "design"
    """[-] `design`: the kind's own design from the keys above; `robust`: the two-dimensional robust tuning picks
    the kind's search-space parameters (`mpc`: `weight_move`, `weight_bend`; `pi`: the closed-loop time constant;
    `mpadrc`: `ms_max`) for the least predicted 2-sigma of this run's disturbance that meets the robustness target
    below over the uncertainty below (one beam)."""
    gain_uncertainty: number(ge=0.0, lt=1.0) = 0.2
    """[fraction] Relative uncertainty of the response gain (the true gain is `1 +/- this` times the model's),
    for the robustness analysis of every run and the robust tuning."""
    width_uncertainty: number(ge=0.0, lt=1.0) = 0.1
    """[fraction] Relative uncertainty of the response width."""
    shift_uncertainty: number(ge=0.0, lt=10.0) = 0.2
    """[actuator spacings] Misalignment uncertainty: the true map shifted by up to this either way."""
    robust_ms_max: number(gt=1.0) = 2.0
    """[-] Robust tuning target: largest peak sensitivity over the uncertainty grid (every spatial mode)."""
    robust_margin_min: PosReal = 1.0
    """[-] Robust tuning target: smallest small-gain robust stability margin (`>= 1`: stable over the whole set)."""
    #: options of the kind that are not keys above (a kind defined later)
    extra: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        # Overrides the base check: unknown keys may be the kind's own options, checked below.
        if isinstance(data, BaseModel):
            return data
        if not isinstance(data, dict):
            raise PydanticCustomError("not_table", "must be a table (got {got})", {"got": show(data)})
        if "extra" in data:
            raise PydanticCustomError("unknown_key", "unknown key {key!r}", {"key": "extra", "allowed": ", ".join(
                k for k in cls.model_fields if k != "extra")})
        fixed = {k: v for k, v in data.items() if k in cls.model_fields}
        fixed["extra"] = {k: v for k, v in data.items() if k not in cls.model_fields}
        return fixed

    @model_validator(mode="after")
    def _check(self) -> "ControlConfig":
        from ..control.cd import cd_kind_options, cd_kinds

        kinds = cd_kinds()
        if self.kind not in kinds:
            raise field_error("kind", f"unknown CD controller kind {self.kind!r} (allowed: "
                                      f"{', '.join(sorted(kinds))})")
        options = cd_kind_options(self.kind)
        for key, v in self.extra.items():
            if key not in options:
                allowed = ", ".join([k for k in type(self).model_fields if k != "extra"]
                                    + [k for k in options if k not in type(self).model_fields])
                raise field_error(key, f"unknown key (allowed in [control]: {allowed})")
            default = options[key]
            want = type(default) if isinstance(default, (bool, str, int)) else float
            if want is int and (isinstance(v, bool) or not isinstance(v, int)):
                raise field_error(key, f"must be an integer (got {show(v)})")
            if want is bool and not isinstance(v, bool):
                raise field_error(key, f"must be true or false (got {show(v)})")
            if want is str and not isinstance(v, str):
                raise field_error(key, f"must be a string (got {show(v)})")
            if want is float:
                try:
                    check_number(v)
                except ValueError as exc:
                    raise field_error(key, str(exc)) from None
        if self.disturbance_model == "kalman" and self.tuning == "robust":
            raise field_error("tuning", "the robust tuning analyses the CD-MPC with the step disturbance model; "
                                        "with disturbance_model = \"kalman\" use tuning = \"design\"")
        given = [getattr(self, k) is not None for k in ("wc_ts", "wo_wc", "pm", "tf_ts", "b0_factor")]
        if any(given) and not all(given):
            raise ValueError("give all of wc_ts, wo_wc, pm, tf_ts, b0_factor (explicit M-PADRC "
                             "tuning) or none of them (the robust tuning procedure)")
        return self

    def options(self) -> dict[str, Any]:
        """The options the kind's design function takes, from this table."""
        from ..control.cd import cd_kind_options

        return {k: self.extra[k] if k in self.extra else getattr(self, k) for k in cd_kind_options(self.kind)
                if k in self.extra or k in type(self).model_fields}


class LimitsConfig(Table):
    """``[limits]``: actuator limits (None: unlimited)."""

    u_min: Real | None = -20.0
    """[unit of valve opening] Lower actuator limit (`<= 0`: the runs start at 0); none: unlimited."""
    u_max: Real | None = 20.0
    """[unit of valve opening] Upper actuator limit (`> u_min`, `>= 0`); none: unlimited."""
    max_move: PosReal | None = 2.0
    """[unit of valve opening per scan] Largest move of one actuator per control interval; none: unlimited."""
    max_diff1: PosReal | None = None
    """[unit of valve opening] Largest difference between neighbours; none: unlimited."""
    max_diff2: PosReal | None = None
    """[unit of valve opening] Largest second difference (bending); none: unlimited."""
    """[unit of valve opening] Largest second difference (bending); none: unlimited."""
    average_min: Real | None = None
    """[unit of valve opening] Lowest average of the beam (`<= 0`); none: unlimited. Honoured by `mpc` (and the
    projection of every kind); the exported beam code refuses it."""
    average_max: Real | None = None
    """[unit of valve opening] Highest average of the beam (`>= 0`, `> average_min`); none: unlimited."""

    @model_validator(mode="after")
    def _check(self) -> "LimitsConfig":
        if self.u_min is not None and self.u_max is not None and self.u_min >= self.u_max:
            raise field_error("u_min", f"must be < u_max = {self.u_max!r} (got {self.u_min!r})")
        if self.u_min is not None and self.u_min > 0 or self.u_max is not None and self.u_max < 0:
            raise ValueError("the limits must contain the operating point u = 0 (the runs start there)")
        if self.average_min is not None and self.average_max is not None and self.average_min >= self.average_max:
            raise field_error("average_min", f"must be < average_max = {self.average_max!r} "
                                             f"(got {self.average_min!r})")
        if self.average_min is not None and self.average_min > 0 or \
                self.average_max is not None and self.average_max < 0:
            raise ValueError("the average limits must contain the operating point's average 0 (the runs start there)")
        return self

    def build(self):
        """The :class:`~papercd.control.cd.ActuatorLimits`."""
        from ..control.cd import ActuatorLimits

        return ActuatorLimits(self.u_min, self.u_max, self.max_move, self.max_diff1, self.max_diff2,
                              self.average_min, self.average_max)


class BeamDynamicsConfig(Table):
    """``[beam.dynamics]``: the FOPDT of one more beam's zones (the machine speed is ``[dynamics]``'s)."""

    gain: NonZeroReal = 1.14
    """[g/m^2 per unit of the actuator] Gain of this beam's zones."""
    time_constant: PosReal = 2.43
    """[s] Lag of this beam's zones."""
    delay: NonNegReal = 8.0
    """[s] Dead time of this beam's zones at nominal speed."""


class BeamConfig(Table):
    """``[[beam]]``: one more actuator beam acting on the same profile (e.g. a steam box beside the dilution beam).

    The first beam is ``[machine]``, ``[response]``, ``[dynamics]`` and
    ``[limits]``; every ``[[beam]]`` adds one, with its own zones, response,
    dynamics and limits (sub-tables ``[beam.response]``, ``[beam.dynamics]``,
    ``[beam.limits]``), on the same bins and sheet. Only a kind for several
    beams (``"mpc"``) controls them.
    """

    name: str = ""
    """[-] Name of the beam in the summary (default `beam 2`, `beam 3`, ...)."""
    n_zones: integer(ge=1, le=300) = 14
    """[-] Actuator zones of this beam."""
    zone_width_mm: PosReal = 470.0
    """[mm] Actuator spacing of this beam."""
    low_offset_mm: NonNegReal = 0.0
    """[mm] Actuated width beyond the low sheet edge."""
    high_offset_mm: NonNegReal = 0.0
    """[mm] Actuated width beyond the high sheet edge."""
    edge_shrinkage_ratio: number(ge=1.0) = 1.0
    """[-] Edge over centre shrinkage of this beam's map."""
    padding: _PAD = "none"
    """[-] Edge behaviour of this beam's true process (as `machine.padding`)."""
    shift_mm: Real = 0.0
    """[mm] Misalignment of this beam's true map against the controller's."""
    weight_move: NonNegReal | None = None
    """[-] CD-MPC move weight of this beam; none: `control.weight_move`."""
    weight_u: NonNegReal | None = None
    """[-] CD-MPC setpoint weight of this beam; none: `control.weight_u`."""
    weight_bend: NonNegReal | None = None
    """[-] CD-MPC bending weight of this beam; none: `control.weight_bend`."""
    response: ResponseConfig = Field(default_factory=ResponseConfig)
    """This beam's spatial response."""
    dynamics: BeamDynamicsConfig = Field(default_factory=BeamDynamicsConfig)
    """This beam's zone dynamics."""
    limits: LimitsConfig = Field(default_factory=LimitsConfig)
    """This beam's actuator limits."""


class RunConfig(Table):
    """``[run]``: length, simulation step and evaluation window."""

    n_scans: integer(ge=2) = 90
    """[scans] Length of the run."""
    dt: PosReal = 0.1
    """[s] Simulation step of the zone dynamics."""
    eval_start_scan: integer(ge=0) | None = None
    """[scans] First scan of the metrics window (`< n_scans`); none: the second half."""


class CDConfig(Table):
    """A CD simulation configuration (one TOML file; every table optional)."""

    description: str = ""
    """[-] Free text, copied into the summary."""
    machine: MachineConfig = Field(default_factory=MachineConfig)
    """Beam, sheet and edges."""
    response: ResponseConfig = Field(default_factory=ResponseConfig)
    """Spatial response."""
    dynamics: DynamicsConfig = Field(default_factory=DynamicsConfig)
    """Zone dynamics."""
    misalignment: MisalignmentConfig = Field(default_factory=MisalignmentConfig)
    """True map against the controller's."""
    scanner: ScannerConfig = Field(default_factory=ScannerConfig)
    """Scanning gauge and separation."""
    disturbance: DisturbanceConfig = Field(default_factory=DisturbanceConfig)
    """CD and MD disturbances."""
    control: ControlConfig = Field(default_factory=ControlConfig)
    """The CD controller."""
    limits: LimitsConfig = Field(default_factory=LimitsConfig)
    """Actuator limits."""
    run: RunConfig = Field(default_factory=RunConfig)
    """Run length and step."""
    beam: list[BeamConfig] = Field(default_factory=list)
    """More actuator beams on the same profile (`[[beam]]`, e.g. a steam box beside the dilution beam)."""

    @model_validator(mode="after")
    def _check(self) -> "CDConfig":
        s, dt = self.scanner.scan_time, self.run.dt
        ratio = s / dt
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ValueError(f"scanner.scan_time={s} must be a whole multiple of run.dt={dt}")
        if self.control.start_scan >= self.run.n_scans:
            raise ValueError(f"control.start_scan={self.control.start_scan} must be < run.n_scans={self.run.n_scans}")
        if self.run.eval_start_scan is not None and self.run.eval_start_scan >= self.run.n_scans:
            raise ValueError(f"run.eval_start_scan={self.run.eval_start_scan} must be < run.n_scans")
        cm = self.control.model
        if cm is not None and len(cm.boundaries) != self.machine.n_zones + 1:
            raise ValueError(f"control.model.boundaries has {len(cm.boundaries)} values; machine.n_zones = "
                             f"{self.machine.n_zones} needs {self.machine.n_zones + 1}")
        if self.beam:
            from ..control.cd import cd_kind_multi_beam

            if self.control.kind != "none" and not cd_kind_multi_beam(self.control.kind):
                raise field_error("control.kind", f"{self.control.kind!r} controls one actuator beam; with "
                                                  f"{1 + len(self.beam)} beams ([[beam]]) use a kind for several "
                                                  "(\"mpc\") or \"none\"")
            if self.control.tuning == "robust":
                raise field_error("control.tuning", "the robust tuning is for one actuator beam; with [[beam]] "
                                                    "tune the weights by hand (tuning = \"design\")")
            if self.control.model is not None:
                raise field_error("control.model", "an identified controller model is for one actuator beam; "
                                                   "with [[beam]] the controller uses the beams' nominal models")
            names = [b.name for b in self.beam if b.name]
            if len(set(names)) != len(names):
                raise field_error("beam", f"beam names must be distinct, got {names}")
        if self.control.model is not None and self.control.tuning == "robust":
            raise field_error("control.tuning", "the robust tuning analyses the nominal process model; with "
                                                "[control.model] use tuning = \"design\"")
        if self.scanner.bidirectional and self.control.scan_delay == "per_zone" and self.control.kind != "none":
            raise ValueError("control.scan_delay='per_zone' assumes forward scans; with scanner.bidirectional = "
                             "true a zone's path delay alternates, use control.scan_delay = 'uniform'")
        return self


@dataclass
class _ControllerModel:
    """The controller's side of a process (what a CD design reads) when ``[control.model]`` replaces it."""

    G_model: np.ndarray
    model_map: Any
    dynamics: Any
    model_padding: str


@dataclass
class CDSetup:
    """Objects built from a :class:`CDConfig` (see :func:`build_cd`)."""

    config: CDConfig
    process: Any
    gauge: ScanningGauge
    separator: MDCDSeparator
    disturbance: CDDisturbance
    """CD and MD disturbances."""
    limits: Any
    """Actuator limits."""
    controller: Any
    speed: Any
    info: dict[str, Any]


def build_cd(config: Any) -> CDSetup:
    """Validate a configuration (dict or :class:`CDConfig`) and build every object of the run."""
    from ..control.cd import design_cd
    from ..plant.cd import MultiBeamCDProcess, SpatialResponse
    from .config import ConfigError
    from ..plant.disturbances import FilteredNoise, Sine
    from ..plant.fopdt import FOPDT

    cfg = validate(CDConfig, config)
    mc, dc, sc, cc = cfg.machine, cfg.dynamics, cfg.scanner, cfg.control
    dyn = FOPDT(dc.gain, dc.time_constant, dc.delay)
    proc = CDProcess(n_zones=mc.n_zones, n_bins=mc.n_bins, zone_width_mm=mc.zone_width_mm,
                     sheet_width_mm=mc.sheet_width_mm, low_offset_mm=mc.low_offset_mm,
                     high_offset_mm=mc.high_offset_mm, edge_shrinkage_ratio=mc.edge_shrinkage_ratio,
                     response=SpatialResponse(cfg.response.width, cfg.response.attenuation,
                                              cfg.response.divergence),
                     dynamics=dyn, padding=mc.padding, model_padding=mc.model_padding,
                     shift_mm=cfg.misalignment.shift_mm, shrinkage_error=cfg.misalignment.shrinkage_error)
    gauge = ScanningGauge(mc.n_bins, sc.scan_time, noise_std=sc.noise_std, bidirectional=sc.bidirectional,
                          seed=sc.seed)
    sep = MDCDSeparator(sc.separation, sc.filter_factor, sc.scan_time, sc.fit_scans, sc.fit_degree)
    d = cfg.disturbance
    md = None
    if d.md_amplitude > 0:
        md = Sine(d.md_amplitude, d.md_period)
    if d.md_noise_std > 0:
        noise = FilteredNoise(d.md_noise_std, d.md_noise_time_constant, seed=d.seed + 1)
        md = noise if md is None else md + noise
    dist = CDDisturbance(smooth_std=d.smooth_std, smooth_correlation=d.smooth_correlation, streaks=d.streaks,
                         streak_amplitude=d.streak_amplitude, streak_width_mm=d.streak_width_mm,
                         edge_amplitude=d.edge_amplitude, edge_width_mm=d.edge_width_mm, drift_std=d.drift_std,
                         drift_time_constant=d.drift_time_constant, md=md, seed=d.seed)
    limits = cfg.limits.build()
    if cfg.beam:
        beams, names, lims = [proc], ["beam 1"], [limits]
        for i, b in enumerate(cfg.beam):
            try:
                beams.append(CDProcess(n_zones=b.n_zones, n_bins=mc.n_bins, zone_width_mm=b.zone_width_mm,
                                       sheet_width_mm=float(proc.sheet_width_mm), low_offset_mm=b.low_offset_mm,
                                       high_offset_mm=b.high_offset_mm, edge_shrinkage_ratio=b.edge_shrinkage_ratio,
                                       response=SpatialResponse(b.response.width, b.response.attenuation,
                                                                b.response.divergence),
                                       dynamics=FOPDT(b.dynamics.gain, b.dynamics.time_constant, b.dynamics.delay),
                                       padding=b.padding, shift_mm=b.shift_mm))
            except ValueError as exc:
                raise ConfigError(f"beam.{i}", str(exc)) from None
            names.append(b.name or f"beam {i + 2}")
            lims.append(b.limits.build())
        proc = MultiBeamCDProcess(beams, names)
        limits = lims
    speed: Any = dc.speed
    if isinstance(speed, SpeedProfile):
        speed = speed.build()
    elif speed == 1.0:
        speed = None
    if cc.kind != "none":
        for b in proc.beams:
            _check_bins(b, cc.cutoff, mc.n_bins, b.n_zones)
    view: Any = proc
    if cc.model is not None:  # the controller's own (identified) model instead of the nominal one
        from ..plant.cd import ZoneMap, interaction_matrix

        cm = cc.model
        model_map = ZoneMap(boundaries=np.asarray(cm.boundaries), n_bins=mc.n_bins, bin_width_mm=proc.bin_width_mm)
        g_model = interaction_matrix(model_map, SpatialResponse(cm.width, cm.attenuation, cm.divergence),
                                     padding=proc.model_padding)
        view = _ControllerModel(G_model=g_model, model_map=model_map,
                                dynamics=FOPDT(cm.gain, cm.time_constant, cm.delay), model_padding=proc.model_padding)
    options = cc.options()
    # the Kalman disturbance model's statistics: the run's own drift and scanner noise unless given
    for key, run_value in (("drift_std", cfg.disturbance.drift_std),
                           ("drift_correlation", cfg.disturbance.smooth_correlation),
                           ("drift_time_constant", cfg.disturbance.drift_time_constant),
                           ("model_noise_std", sc.noise_std)):
        if key in options and options[key] is None:
            options[key] = run_value
    if cfg.beam:
        # per-beam MPC weights: a [[beam]] table's own, else [control]'s
        for key in ("weight_move", "weight_u", "weight_bend"):
            if key in options:
                options[key] = [options[key]] + [options[key] if getattr(b, key) is None else getattr(b, key)
                                                 for b in cfg.beam]
    if cc.tuning == "robust" and cc.kind != "none":
        from ..analysis.cd_spatial import ModelUncertainty
        from ..tuning.cd_tuning import Scenario, tune_cd

        unc = ModelUncertainty(cc.gain_uncertainty, cc.width_uncertainty, cc.shift_uncertainty)
        # the run's own disturbance (static profile and drift, known before the run) and scanner noise
        profiles = disturbance_profiles(dist, proc, sc.scan_time, cfg.run.n_scans)[cc.start_scan:]
        w0 = cfg.run.n_scans // 2 if cfg.run.eval_start_scan is None else cfg.run.eval_start_scan
        scenario = Scenario(profiles, sc.noise_std, max(w0 - cc.start_scan, 0))
        try:
            ctrl, info = tune_cd(cc.kind, proc, limits, sc.scan_time, filter_factor=sc.filter_factor,
                                 options=options, uncertainty=unc, ms_max=cc.robust_ms_max,
                                 margin_min=cc.robust_margin_min, scenario=scenario)
        except ValueError as exc:
            raise ConfigError("control.tuning", str(exc)) from None
        info = {"kind": cc.kind, **info}
    else:
        ctrl, info = design_cd(cc.kind, view, limits, sc.scan_time, filter_factor=sc.filter_factor, **options)
    if cc.model is not None:
        info["controller_model"] = "control.model"
    return CDSetup(cfg, proc, gauge, sep, dist, limits, ctrl, speed, info)


def disturbance_profiles(disturbance: CDDisturbance, process: Any, scan_time: float, n_scans: int) -> np.ndarray:
    """The true profile at the end of each scan with every actuator at 0: static part and drift (K, M).

    This is what the open-loop run records as ``profile`` (the MD variation is
    uniform across the sheet and not part of it).

    Parameters
    ----------
    disturbance : CDDisturbance
        The disturbance.
    process : CDProcess or MultiBeamCDProcess
        The process (its true map places the disturbance).
    scan_time : float
        Scan time.
    n_scans : int
        Scans.

    Returns
    -------
    numpy.ndarray (n_scans, M)
    """
    d = disturbance.static_profile(process.true_map)
    drift = disturbance.drift_profiles(process.true_map, scan_time * np.arange(n_scans + 1))
    out = np.tile(d, (n_scans, 1))
    if drift is not None:
        out = out + drift[1:]
    return out


def _check_bins(proc: Any, cutoff: float, n_bins: int, n_zones: int) -> None:
    """Refuse a scanner too coarse for the actuator zones (before the controller design fails on it).

    The controllable spatial band reaches ``cutoff / (2 actuator spacings)``; the bins sample the
    sheet at ``1 / bin width``, so they resolve that band only if ``cutoff / (2 zone width) <=
    1 / (2 bin width)``, i.e. every zone spans at least ``cutoff`` bins on the sheet. Coarser, the
    band aliases and the zone model's mode gains run to thousands, which the design reports as a
    tuning failure.
    """
    from .config import ConfigError

    widths = np.diff(proc.model_map.boundaries)  # zone widths on the sheet, in bins
    narrowest = float(widths.min())
    if narrowest < cutoff:
        need = int(math.ceil(n_bins * cutoff / narrowest))
        raise ConfigError("machine.n_bins", f"too few bins for the zones: {n_bins} bins over {n_zones} zones "
                          f"gives {narrowest:.3g} bin(s) to the narrowest zone on the sheet, and the controllable "
                          f"band (control.cutoff = {cutoff:g}) needs at least {cutoff:g}: use n_bins >= {need}, "
                          "or a lower control.cutoff")


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def run_cd_config(config: dict, out_dir: str | Path) -> dict:
    """Run a CD configuration: open loop and closed loop, figures, tables, metrics.

    Parameters
    ----------
    config : dict or CDConfig
        A parsed TOML document (see :class:`CDConfig`; ``examples/cd_pilot_64.toml``).
    out_dir : str or Path
        Directory for the outputs (created if missing):
        ``heatmap.png``, ``actuators.png``, ``two_sigma.png``, ``spectra.png``,
        ``metrics.csv``/``.parquet`` (one row), ``trend.csv``/``.parquet`` (per
        scan, both runs), ``actuators.csv``/``.parquet`` (closed loop),
        ``profiles.parquet`` (both runs, one row per scan and bin) and
        ``summary.json`` (configuration, controller design, metrics).

    Returns
    -------
    dict
        The metrics of :func:`cd_metrics` (plain floats), plus ``wall_time_s``.

    Raises
    ------
    papercd.app.config.ConfigError
        An invalid configuration (one line naming the field and what is allowed);
        nothing is written.
    """
    import json
    import time

    import pandas as pd

    from ..sim import cd_plots as fig
    from . import cd_figures as cdfig

    t0 = time.perf_counter()
    setup = build_cd(config)
    cfg = setup.config
    _check_cd_memory(setup)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    common = dict(gauge=setup.gauge, separator=setup.separator, disturbance=setup.disturbance, dt=cfg.run.dt,
                  speed=setup.speed)
    open_run = simulate_cd(setup.process, None, cfg.run.n_scans, **common)
    closed_run = open_run
    if setup.controller is not None:
        closed_run = simulate_cd(setup.process, setup.controller, cfg.run.n_scans, control_start=cfg.control.start_scan,
                                 **common)
    metrics = cd_metrics(open_run, closed_run, window_start=cfg.run.eval_start_scan,
                         basis_weight=cfg.machine.grade_basis_weight, limits=setup.limits)
    proj = getattr(setup.controller, "projector", None)
    if proj is not None:
        metrics.update({f"projection_{k}": float(v) for k, v in proj.counts.items()})
    w0 = int(metrics["window_start_scan"])
    assessment = assess_cd(setup, open_run, closed_run, w0)
    metrics.update(assessment["metrics"])
    metrics["wall_time_s"] = time.perf_counter() - t0

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # matplotlib's tight-layout chatter on tiny figures
        figures = {"heatmap.png": fig.plot_profile_heatmaps(open_run, closed_run),
                   "actuators.png": fig.plot_actuator_profile(closed_run),
                   "two_sigma.png": fig.plot_two_sigma_trend(open_run, closed_run,
                                                             basis_weight=cfg.machine.grade_basis_weight),
                   "spectra.png": fig.plot_profile_spectra(open_run, closed_run, window_start=cfg.run.eval_start_scan),
                   "best_achievable.png": cdfig.plot_best_achievable(
                       open_run, closed_run, assessment["best"], w0, predicted=metrics.get("two_sigma_predicted"),
                       basis_weight=cfg.machine.grade_basis_weight)}
        if assessment["spatial"] is not None:
            figures["spatial.png"] = cdfig.plot_spatial_analysis(
                assessment["spatial"], title=f"two-dimensional analysis of the {cfg.control.kind!r} loop")
        for name, f in figures.items():
            f.savefig(out / name, dpi=110)
            fig.close(f)
    mdf = pd.DataFrame([metrics])
    mdf.to_csv(out / "metrics.csv", index=False)
    mdf.to_parquet(out / "metrics.parquet", index=False)
    trend = open_run.to_pandas().add_prefix("open_").rename(columns={"open_scan": "scan", "open_t": "t"})
    trend = trend.join(closed_run.to_pandas().drop(columns=["scan", "t"]).add_prefix("closed_"))
    trend.to_csv(out / "trend.csv", index=False)
    trend.to_parquet(out / "trend.parquet", index=False)
    act = closed_run.actuators_frame()
    act.to_csv(out / "actuators.csv", index=False)
    act.to_parquet(out / "actuators.parquet", index=False)
    prof = pd.concat([open_run.profiles_frame().assign(run="open"), closed_run.profiles_frame().assign(run="closed")],
                     ignore_index=True)
    prof.to_parquet(out / "profiles.parquet", index=False)
    dumped = cfg.model_dump()
    dumped["control"].update(dumped["control"].pop("extra"))  # a later kind's options beside the others
    summary = {"description": cfg.description, "config": dumped, "controller": setup.info,
               "process": setup.process.to_dict(), "metrics": metrics,
               "spatial_analysis": None if assessment["spatial"] is None else assessment["spatial"].summary()}
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2))
    return metrics


#: estimate_cd_memory's names of what sizes a CD run, as configuration paths
_CD_PATHS = {"n_scans": "run.n_scans", "dt": "run.dt", "scan_time": "scanner.scan_time",
             "n_bins": "machine.n_bins", "n_zones": "machine.n_zones", "dynamics.delay": "dynamics.delay",
             "speed": "dynamics.speed"}


def _check_cd_memory(setup: CDSetup) -> None:
    """Refuse a CD run whose runs and outputs would not fit in memory, before any of it is allocated.

    What ``papercd cd`` holds at once: the open and the closed run
    (:func:`papercd.sim.memory.estimate_cd_memory` each) and, while writing
    ``profiles.parquet``, the long table of both runs' profiles (7 columns of
    ``n_scans x n_bins`` rows per run, built, concatenated and converted to
    Arrow: about two copies at once, as measured). The controller's design and
    the figures (drawn one at a time) are not counted: the first does not grow
    with the run, the second take less than the table.

    Raises
    ------
    ConfigError
        Over the limit: one line naming the field that sizes it most
        (``run.n_scans``, ``machine.n_bins``, ...), the estimate and the limit.
    """
    from ..sim.memory import MemoryEstimate, RunTooLargeError, check_memory, estimate_cd_memory
    from ._schema import ConfigError

    cfg = setup.config
    runs = 2 if setup.controller is not None else 1
    one = estimate_cd_memory(setup.process, cfg.run.n_scans, dt=cfg.run.dt, scan_time=setup.gauge.scan_time,
                             speed=setup.speed, md=getattr(setup.disturbance, "md", None) is not None)
    rows = float(cfg.run.n_scans) * setup.process.n_bins
    parts = [(f"{what} ({runs} runs)", runs * nb, f"{runs} x {how}", params) for what, nb, how, params in one.parts]
    parts.append(("profiles table", 2 * runs * 7 * 8 * rows,
                  f"2 copies x {runs} runs x 7 columns x {rows:,.0f} rows (n_scans x n_bins)", ("n_scans", "n_bins")))
    parts.sort(key=lambda p: -p[1])
    job = MemoryEstimate(float(sum(p[1] for p in parts)), tuple(parts))
    try:
        check_memory(job, "papercd cd", "the runs and their outputs need")
    except RunTooLargeError as exc:
        first = exc.parameters[0] if exc.parameters else "run.n_scans"
        raise ConfigError(_CD_PATHS.get(first, first), " ".join(str(exc).split())) from None


def _with_model_file(data: dict[str, Any], config_path: Path) -> dict[str, Any]:
    """``[control] model = "FILE"``: the ``[model]`` table of FILE (relative to the configuration) inlined."""
    import tomllib

    from ._schema import ConfigError

    control = data.get("control")
    ref = control.get("model") if isinstance(control, dict) else None
    if not isinstance(ref, str):
        return data
    path = config_path.parent / ref
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError("control.model", f"file not found: {path}") from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError("control.model", f"{path}: cannot be read as TOML ({exc})") from None
    if not isinstance(doc.get("model"), dict):
        raise ConfigError("control.model", f"{path} has no [model] table (write it with papercd identify-cd)")
    return {**data, "control": {**control, "model": doc["model"]}}


def assess_cd(setup: CDSetup, open_run: Any, closed_run: Any, window_start: int) -> dict[str, Any]:
    """The performance assessment of a run: best achievable, variance partition, band split, prediction, 2-D analysis.

    Parameters
    ----------
    setup : CDSetup
        What :func:`build_cd` built.
    open_run, closed_run : CDResult
        The runs of :func:`run_cd_config`.
    window_start : int
        First scan of the metrics window.

    Returns
    -------
    dict
        ``metrics`` (plain floats, added to ``metrics.csv``), ``best``
        (:class:`~papercd.analysis.cd_performance.BestAchievable`), ``spatial``
        (:class:`~papercd.analysis.cd_spatial.SpatialAnalysis` or None: several beams,
        open loop, or a kind without one).
    """
    from ..analysis.cd_performance import (band_split, best_achievable, ideal_causal, predict_nominal_run,
                                           variance_partition)
    from ..analysis.cd_spatial import ModelUncertainty, modal_model, predicted_variance, spatial_analysis
    from ..control.cd import CDMPC, DecentralisedCD

    cfg, proc, ctrl = setup.config, setup.process, setup.controller
    w0 = window_start
    noise = cfg.scanner.noise_std
    # The measured profile's floor: what the gauge shows that is not the sheet's CD profile (scanner noise and
    # the MD variation the separation leaves), as the open-loop run recorded it; no CD actuator removes it.
    meas_err = _pooled(open_run.cd_raw[w0:] - open_run.profile[w0:]) / 2.0
    temporal = temporal_limit(setup)
    if w0 < temporal.lead:  # a window that starts before any decision could show: the static limit only
        temporal = None
    best = best_achievable(open_run.profile[w0:], proc.G_true, proc.zone_gains, setup.limits,
                           beam_sizes=proc.beam_sizes, noise_std=meas_err, temporal=temporal,
                           scans=np.arange(w0, open_run.profile.shape[0]))
    bw = cfg.machine.grade_basis_weight
    m: dict[str, float] = {}
    after = _pooled(closed_run.profile[w0:])
    after_meas = _pooled(closed_run.cd_raw[w0:])
    ratio = lambda a, b: a / b if b > 0 else float("inf")  # noqa: E731
    # the physical limit of a causal loop (static residual + what it cannot know when it acts), and the
    # static oracle's (each scan's disturbance known exactly) beside it
    m["two_sigma_best_achievable"] = best.two_sigma
    m["two_sigma_best_achievable_pct"] = 100.0 * best.two_sigma / bw
    m["ratio_to_best"] = ratio(after, best.two_sigma)
    m["two_sigma_best_static"] = best.two_sigma_static
    m["ratio_to_best_static"] = ratio(after, best.two_sigma_static)
    m["two_sigma_best_unpredictable"] = best.two_sigma_unpredictable
    m["two_sigma_measurement_error"] = 2.0 * meas_err
    m["two_sigma_scanner_noise"] = 2.0 * noise
    m["two_sigma_best_achievable_measured"] = best.two_sigma_measured
    m["ratio_to_best_measured"] = ratio(after_meas, best.two_sigma_measured)
    m["ratio_to_best_static_measured"] = ratio(after_meas, float(np.hypot(best.two_sigma_static, 2.0 * meas_err)))
    if temporal is not None:
        # a reference, not a bound: the ideal causal controller fed what the open-loop gauge and separation gave
        ideal = ideal_causal(open_run.profile, open_run.cd_raw, proc.G_true * np.asarray(proc.zone_gains)[None, :],
                             temporal, w0)
        m["two_sigma_ideal_on_gauge"] = ideal
        m["ratio_to_ideal_on_gauge"] = ratio(after, ideal)
    part = variance_partition(closed_run.scan[w0:])
    m.update({f"scan_{k}": v for k, v in part.to_dict().items()})
    for label, run in (("open", open_run), ("closed", closed_run)):
        sp = band_split(run.profile[w0:], run.bin_width_mm, run.zone_spacing_mm)
        m[f"{label}_variance_controllable"] = sp.controllable
        m[f"{label}_variance_uncontrollable"] = sp.rest
        m[f"{label}_controllable_fraction"] = sp.controllable_fraction
    spatial = modal = None
    alpha, ts = cfg.scanner.filter_factor, cfg.scanner.scan_time
    # the linear analysis is of the step disturbance model's loop (the Kalman estimator is time-varying)
    if (isinstance(ctrl, (CDMPC, DecentralisedCD)) and len(proc.beam_sizes) == 1
            and getattr(ctrl, "estimator", None) is None):
        cc = cfg.control
        unc = ModelUncertainty(cc.gain_uncertainty, cc.width_uncertainty, cc.shift_uncertainty)
        spatial = spatial_analysis(ctrl, proc, unc, filter_factor=alpha)
        m.update({f"robust_{k}": float(v) for k, v in spatial.summary().items()})
        modal = modal_model(ctrl, proc)
        start = cfg.control.start_scan
        dyn = predicted_variance(modal, open_run.profile[start:], ts, alpha, window_start=max(w0 - start, 0),
                                 noise_std=noise)
        m["two_sigma_predicted_dynamic"] = dyn["two_sigma"]
        m["prediction_error_dynamic"] = dyn["two_sigma"] / after - 1.0 if after > 0 else float("nan")
    if isinstance(ctrl, CDMPC):
        # the fast prediction: the controller on its own model at the scan rate, fed the open-loop record
        # (drift, MD variation, noise as they were); the steady state alone misses tracking and noise
        pred = predict_nominal_run(ctrl, proc, open_run, setup.gauge, setup.separator,
                                   control_start=cfg.control.start_scan, window_start=w0)
        m["two_sigma_predicted"] = pred.two_sigma
        m["prediction_error"] = pred.two_sigma / after - 1.0 if after > 0 else float("nan")
        m["two_sigma_predicted_measured"] = pred.two_sigma_measured
        # the steady state the CD-MPC reaches on each window scan's disturbance, held (exact, limits included)
        prob = ctrl.steady_state_problem()
        var_ss = float(np.mean([prob.solve(d, ctrl.target).two_sigma ** 2 / 4.0 for d in open_run.profile[w0:]]))
        m["two_sigma_predicted_steady"] = 2.0 * math.sqrt(var_ss)
        m.update({f"mpc_{k}": float(v) for k, v in ctrl.counts.items()})
    return {"metrics": m, "best": best, "spatial": spatial}


def temporal_limit(setup: CDSetup) -> Any:
    """The run's :class:`~papercd.analysis.cd_performance.TemporalLimit`: drift statistics, scanner noise, lead.

    The drift's covariance and AR(1) coefficient per scan come from the
    disturbance (:meth:`~papercd.plant.cd.CDDisturbance.drift_covariance`),
    the noise is the scanner's nominal white noise, and the lead is ``1 +
    floor(dead time / scan time)`` with the shortest dead time of the true
    process's beams (a move decided at a scan's end first shows in the true
    profile at the end of the next scan when the dead time is shorter than a
    scan). Everything a real loop lacks besides (the MD variation in the
    separated profile, the scan's sampling of each bin at its own time, the
    transient of the zone dynamics) is left out, so the limit is optimistic.
    """
    from ..analysis.cd_performance import TemporalLimit

    proc, ts = setup.process, setup.config.scanner.scan_time
    dist = setup.disturbance
    cov = dist.drift_covariance(proc.true_map)
    phi = dist.drift_phi(ts)
    dead = min(float(np.min(b.dynamics.delay)) for b in getattr(proc, "beams", (proc,)))
    return TemporalLimit(None if cov is None else (1.0 - phi * phi) * cov, phi, setup.config.scanner.noise_std,
                         lead=1 + int(math.floor(dead / ts + 1e-9)))


def _pooled(rows: Any) -> float:
    rows = np.asarray(rows, dtype=float)
    return float(2.0 * math.sqrt(np.mean(np.var(rows, axis=1)))) if rows.size else float("nan")


def run_cd(config_path: str | Path, out: str | Path) -> Any:
    """``papercd cd``: read, validate and run a CD configuration file into ``out``.

    Parameters
    ----------
    config_path : str or pathlib.Path
        The TOML file (see :class:`CDConfig`).
    out : str or pathlib.Path
        Existing directory to write into (see :func:`run_cd_config`).

    Returns
    -------
    pandas.DataFrame
        The metrics as a two-column table (``metric``, ``value``).

    Raises
    ------
    papercd.app.config.ConfigError
        Unreadable file or invalid configuration, one line naming the field.
    """
    import pandas as pd

    from .config import ConfigError, load_config

    data = load_config(config_path)
    cd_only = set(CDConfig.model_fields) - {"description", "disturbance"}  # tables simulate has too
    if isinstance(data, dict) and {"simulation", "plant", "controller"} & set(data) and not cd_only & set(data):
        raise ConfigError(str(config_path), "this is a `papercd simulate` configuration (it has "
                          f"{', '.join(f'[{k}]' for k in ('simulation', 'plant', 'controller') if k in data)}): run it "
                          "with `papercd simulate`; `papercd cd` takes a CD configuration ([machine], [control], ...; "
                          "see examples/cd_pilot_64.toml)")
    metrics = run_cd_config(_with_model_file(data, Path(config_path)), out)
    return pd.DataFrame({"metric": list(metrics), "value": list(metrics.values())})
