"""TOML configuration of a closed-loop simulation: schema, validation and object building.

A configuration is a TOML file with these tables (``[plant]``, ``[controller]``
and ``[simulation]`` are required, the rest optional). Top-level keys
(``description``, a bare-number ``setpoint`` or ``speed``) must come before
the first ``[table]`` header, as TOML requires::

    description = "free text"          # optional
    setpoint = 1.0                     # a number (constant), or a [setpoint] signal table;
                                       # default: unit step at t = 0
                                       # (speed = 0.9: a constant relative speed, or [speed] below)

    [simulation]                       # t_end > t_start, dt > 0, (t_end - t_start) a multiple of dt
    t_end = 160.0
    dt = 0.01
    t_start = 0.0

    [plant]                            # FOPDT K / (T s + 1) e^{-l s}; scalars or lists (a batch)
    gain = 1.14                        # non-zero
    time_constant = 2.43               # > 0
    delay = 8.0                        # >= 0

    [controller]                       # (illustrative values)
    kind = "padrc"                     # a kind of papercd.control.registry.CONTROLLERS
    ts = 0.01                          # > 0, a multiple of simulation.dt (default: dt)
    b0 = 0.94                          # the kind's own parameters (its constructor's arguments)
    wc = 0.3
    wo = 1.0
    u_min = -10.0                      # optional limits
    u_max = 10.0
    rate_limit = 5.0

    [controller.model]                 # only kinds that take a `model`; default: [plant]
    gain = 1.14
    time_constant = 2.43
    delay = 8.0

    [[disturbance]]                    # summed input load disturbances (before the dead time)
    type = "step"
    time = 80.0
    size = -0.5

    [[output_disturbance]]             # summed disturbances added to the measurement
    type = "sine"
    amplitude = 0.1
    period = 30.0

    [noise]                            # white measurement noise
    std = 0.01
    seed = 0

    [speed]                            # instead of a bare number: piecewise-linear relative
    times = [0.0, 60.0, 70.0]          # speed through (times[i], values[i]), held outside
    values = [1.0, 1.0, 0.889]

    [metrics]                          # optional; default: windows "tracking" / "disturbance"
    windows = [[0.0, 80.0], [80.0, 160.0]]   # split at the first step disturbance (else one
    names = ["tracking", "disturbance"]      # window "all"); band, bound, ss_span as compute_metrics

    [analysis]                         # optional, `papercd analyze`: robustness-map grid
    gain = [0.5, 1.0, 1.5, 2.0]        # factors of the plant gain (> 0, increasing)
    delay = [0.5, 1.0, 1.5, 2.0]       # factors of the plant delay (>= 0, increasing)
    time_constant = 1.0                # the time-constant factor of the map's slice (> 0)

    [tuning]                           # optional, `papercd tune` (papercd.tune's arguments)
    ms_max = 1.6                       # > 1
    objective = "worst"                # "worst" or "mean" IAE over the set
    # budget = 800                     # candidates to simulate, >= 8; default: tune()'s, 400 per parameter
    seed = 0                           # >= 0
    # tv_max = 6.0                     # > 0; default: tune()'s
    [tuning.uncertainty]               # relative half-ranges of the plant set (corners + centre)
    gain = 0.2                         # in [0, 1)
    time_constant = 0.3                # in [0, 1)
    delay = 0.2                        # in [0, 1]

Signal tables have a ``type`` (``constant``, ``step``, ``ramp``, ``sine``,
``filtered_noise``, ``white_noise``) and the arguments of the classes in
:mod:`papercd.plant.disturbances`.

Every table rejects unknown keys, and values of the wrong type (``"1.14"``
or ``true`` for a number, ``inf``): the mechanism of every configuration of
the application (:mod:`papercd.app._schema`). Errors are collected into one
:class:`ConfigError` whose text is a single line naming the field path and
what is allowed, e.g. ``config error: plant.time_constant: must be > 0 (got -2.43)``.
"""

from __future__ import annotations

from abc import abstractmethod
import inspect
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Callable, Literal, Union

import numpy as np
from pydantic import BaseModel, BeforeValidator, Discriminator, Field, Tag, model_validator
from pydantic_core import PydanticCustomError

from .._toml import dump_toml
from ..sim.metrics import compute_metrics
from ..tuning.robust import DEFAULT_UNCERTAINTY, tune
from ._schema import (ConfigError, Count, NonNegParam, NonNegReal, NonZeroParam, Param, PosParam, PosReal, Real,
                      Seed, Table, check_number, check_param, choice, field_error, integer, number, show,
                      union_labels, validate)

__all__ = [
    "ConfigError",
    "SimulationConfig",
    "load_config",
    "validate_config",
    "build_simulation",
    "metrics_kwargs",
    "normalised_config",
    "dump_toml",
    "controller_kinds",
]


# ------------------------------------------------------------------------- tables
class SimulationTable(Table):
    """``[simulation]``: time grid."""

    t_end: PosReal
    """[s] End of the simulated time; `t_end - t_start` a whole multiple of `dt`."""
    dt: PosReal
    """[s] Simulation step (the plant's; the paper's protocol uses 0.01)."""
    t_start: Real = 0.0
    """[s] Start time (for continuing a run)."""


class PlantTable(Table):
    """``[plant]`` and ``[controller.model]``: FOPDT parameters (scalars or per-loop lists)."""

    gain: NonZeroParam
    """[output unit per input unit] Process gain K (the paper's 1.14 g/m^2 per unit of valve opening)."""
    time_constant: PosParam
    """[s] Lag T of the process."""
    delay: NonNegParam
    """[s] Dead time l at nominal machine speed."""

    def build(self):
        """The :class:`papercd.FOPDT`."""
        from ..plant.fopdt import FOPDT

        return FOPDT(self.gain, self.time_constant, self.delay)


class _SignalTable(Table):
    # pydantic's model metaclass is an ABCMeta, so a signal table without build() cannot be made
    @abstractmethod
    def build(self):
        """The papercd Signal this table describes."""

    def batch_fields(self) -> dict[str, Any]:
        """Fields that may be per-loop lists."""
        return {}


class ConstantSignal(_SignalTable):
    """``type = "constant"``: :class:`papercd.Constant`."""

    type: Literal["constant"]
    """Signal kind."""
    value: Param
    """[signal unit] Constant value."""

    def build(self):
        from ..plant.disturbances import Constant

        return Constant(self.value)

    def batch_fields(self) -> dict[str, Any]:
        return {"value": self.value}


class StepSignal(_SignalTable):
    """``type = "step"``: :class:`papercd.Step`."""

    type: Literal["step"]
    """Signal kind."""
    time: Real = 0.0
    """[s] Switching time."""
    size: Param = 1.0
    """[signal unit] Step height (`size` for `t >= time`, 0 before)."""

    def build(self):
        from ..plant.disturbances import Step

        return Step(self.time, self.size)

    def batch_fields(self) -> dict[str, Any]:
        return {"size": self.size}


class RampSignal(_SignalTable):
    """``type = "ramp"``: :class:`papercd.Ramp`."""

    type: Literal["ramp"]
    """Signal kind."""
    time: Real = 0.0
    """[s] Start of the ramp."""
    slope: Real
    """[signal unit / s] Slope."""
    until: Real | None = None
    """[s] End of the ramp (held afterwards); none: no end; `>= time`."""

    @model_validator(mode="after")
    def _order(self) -> "RampSignal":
        if self.until is not None and self.until < self.time:
            raise field_error("until", f"must be >= time = {self.time!r} (got {self.until!r})")
        return self

    def build(self):
        from ..plant.disturbances import Ramp

        return Ramp(self.time, self.slope, self.until)


class SineSignal(_SignalTable):
    """``type = "sine"``: :class:`papercd.Sine`."""

    type: Literal["sine"]
    """Signal kind."""
    amplitude: Real
    """[signal unit] Amplitude."""
    period: PosReal
    """[s] Period."""
    phase: Real = 0.0
    """[rad] Phase at `time`."""
    time: Real = 0.0
    """[s] Start (0 before)."""

    def build(self):
        from ..plant.disturbances import Sine

        return Sine(self.amplitude, self.period, self.phase, self.time)


class WhiteNoiseSignal(_SignalTable):
    """``type = "white_noise"``: :class:`papercd.WhiteNoise`."""

    type: Literal["white_noise"]
    """Signal kind."""
    std: NonNegReal
    """[signal unit] Standard deviation."""
    seed: Seed = 0
    """[-] Seed of the generator (the same seed gives the same noise)."""
    batch_size: Count = 1
    """[-] Independent columns (1: one sequence shared by every loop)."""

    def build(self):
        from ..plant.disturbances import WhiteNoise

        return WhiteNoise(self.std, self.seed, self.batch_size)


class FilteredNoiseSignal(_SignalTable):
    """``type = "filtered_noise"``: :class:`papercd.FilteredNoise`."""

    type: Literal["filtered_noise"]
    """Signal kind."""
    std: NonNegReal
    """[signal unit] Stationary standard deviation."""
    time_constant: PosReal
    """[s] First-order filter time constant."""
    seed: Seed = 0
    """[-] Seed of the generator (the same seed gives the same noise)."""
    batch_size: Count = 1
    """[-] Independent columns (1: one sequence shared by every loop)."""

    def build(self):
        from ..plant.disturbances import FilteredNoise

        return FilteredNoise(self.std, self.time_constant, self.seed, self.batch_size)


SIGNAL_TYPES: dict[str, type[_SignalTable]] = {
    "constant": ConstantSignal, "step": StepSignal, "ramp": RampSignal, "sine": SineSignal,
    "white_noise": WhiteNoiseSignal, "filtered_noise": FilteredNoiseSignal,
}

union_labels(*SIGNAL_TYPES, key="type", noun="signal type")
Signal = Annotated[Union[ConstantSignal, StepSignal, RampSignal, SineSignal, WhiteNoiseSignal,
                         FilteredNoiseSignal], Field(discriminator="type")]


def _setpoint_in(v: Any) -> Any:
    # A bare number is the common case: a constant setpoint.
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return {"type": "constant", "value": v}
    return v


def _signal_list_in(v: Any) -> Any:
    # One [disturbance] table is accepted as a list of one.
    return [v] if isinstance(v, dict) else v


class NoiseTable(Table):
    """``[noise]``: white measurement noise (:class:`papercd.WhiteNoise`)."""

    std: NonNegReal
    """[output unit] Standard deviation of the white measurement noise."""
    seed: Seed = 0
    """[-] Seed of the generator (the same seed gives the same noise)."""
    batch_size: Count = 1
    """[-] Independent columns (1: one sequence shared by every loop)."""

    def build(self):
        """The :class:`papercd.WhiteNoise`."""
        from ..plant.disturbances import WhiteNoise

        return WhiteNoise(self.std, self.seed, self.batch_size)


class SpeedProfile(Table):
    """``[speed]``: piecewise-linear relative speed through ``(times[i], values[i])``, held outside."""

    times: list[Real]
    """[s] Breakpoint times, strictly increasing."""
    values: list[PosReal]
    """[relative to nominal] Machine speed at each time (linear in between, held outside)."""

    @model_validator(mode="after")
    def _shape(self) -> "SpeedProfile":
        if not self.times:
            raise field_error("times", "must list at least one time (got [])")
        if len(self.values) != len(self.times):
            raise field_error("values", f"must have one value per time: {len(self.times)} times, "
                                         f"{len(self.values)} values")
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise field_error("times", f"must be strictly increasing (got {show(self.times)})")
        return self

    def build(self) -> Callable[[np.ndarray], np.ndarray]:
        """A function of time for :func:`papercd.simulate` (``numpy.interp`` holds the end values)."""
        times, values = np.array(self.times), np.array(self.values)

        def speed(t: np.ndarray) -> np.ndarray:
            return np.interp(t, times, values)

        return speed


def _speed_kind(v: Any) -> str:
    return "speed_profile" if isinstance(v, (dict, SpeedProfile)) else "speed_value"


def _speed_in(v: Any) -> Any:
    if isinstance(v, bool):
        raise ValueError(f"must be a relative speed > 0 or a table {{times, values}} (got {show(v)})")
    if isinstance(v, (int, float)):
        return check_number(v, gt=0.0)
    if not isinstance(v, (dict, SpeedProfile)):
        raise ValueError(f"must be a relative speed > 0 or a table {{times, values}} (got {show(v)})")
    return v


union_labels("speed_value", "speed_profile")
#: A constant relative machine speed, or a piecewise-linear profile (``[speed]``, ``[dynamics.speed]``).
Speed = Annotated[Union[Annotated[float, Tag("speed_value")], Annotated[SpeedProfile, Tag("speed_profile")]],
                  Discriminator(_speed_kind), BeforeValidator(_speed_in)]


def _window(v: Any) -> tuple[float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ValueError(f"must be a pair [t0, t1] (got {show(v)})")
    return check_number(v[0]), check_number(v[1])


_Window = Annotated[tuple[float, float], BeforeValidator(_window)]
_METRIC_DEFAULTS = {k: p.default for k, p in inspect.signature(compute_metrics).parameters.items()}


class MetricsTable(Table):
    """``[metrics]``: windows and band of :meth:`papercd.SimResult.metrics`."""

    windows: list[_Window] | None = None
    """[s] Metric windows `[t0, t1]`, `t0 < t1`; none: split the record at the first step disturbance (else one
    window `all`)."""
    names: list[str] | None = None
    """[-] One name per window; none: `tracking`, `disturbance`, then `w2`, ..."""
    band: PosReal = _METRIC_DEFAULTS["band"]
    """[fraction of the step] Settling and recovery band."""
    bound: PosReal = _METRIC_DEFAULTS["bound"]
    """[multiple of max |r|] A loop whose `|y|` or `|u|` exceeds it is marked unstable."""
    ss_span: PosReal = _METRIC_DEFAULTS["ss_span"]
    """[s] Steady-state error: the mean of `e` over the window's last `ss_span`."""

    @model_validator(mode="after")
    def _consistent(self) -> "MetricsTable":
        if self.windows is not None:
            if not self.windows:
                raise field_error("windows", "must list at least one window [t0, t1]")
            for i, (a, b) in enumerate(self.windows):
                if b <= a:
                    raise field_error(f"windows[{i}]", f"must be [t0, t1] with t0 < t1 (got [{a!r}, {b!r}])")
        if self.names is not None:
            if self.windows is None:
                raise field_error("names", "needs windows")
            if len(self.names) != len(self.windows):
                raise field_error("names", f"must name each window: {len(self.windows)} windows, "
                                            f"{len(self.names)} names")
        return self


def _increasing(name: str, values: list[float] | None) -> None:
    if values is None:
        return
    if not values:
        raise field_error(name, "must list at least one factor (got [])")
    if any(b <= a for a, b in zip(values, values[1:])):
        raise field_error(name, f"must be strictly increasing (got {show(values)})")


class AnalysisTable(Table):
    """``[analysis]``: grid of the robustness map of ``papercd analyze`` (factors of the plant's values)."""

    gain: list[PosReal] | None = None
    """[factor of plant.gain] Gain factors of the robustness map, increasing; none: `papercd analyze`'s grid."""
    delay: list[NonNegReal] | None = None
    """[factor of plant.delay] Delay factors of the robustness map, increasing; none: `papercd analyze`'s grid."""
    time_constant: PosReal = 1.0
    """[factor of plant.time_constant] The time-constant factor of the map's slice."""

    @model_validator(mode="after")
    def _grid(self) -> "AnalysisTable":
        _increasing("gain", self.gain)
        _increasing("delay", self.delay)
        return self


# One copy of the defaults: the library's own (tune()'s signature, DEFAULT_UNCERTAINTY).
_TUNE_DEFAULTS = {k: p.default for k, p in inspect.signature(tune).parameters.items()}
_HalfRange = number(ge=0.0, lt=1.0)
_DelayHalfRange = number(ge=0.0, le=1.0)
_MsMax = number(gt=1.0)
_Objective = choice("worst", "mean")
_Budget = integer(ge=8)


class UncertaintyTable(Table):
    """``[tuning.uncertainty]``: relative half-ranges of the plant set (the 8 corners and the centre).

    The defaults are :data:`papercd.tuning.robust.DEFAULT_UNCERTAINTY`;
    a half-range of 1 or more would give a non-physical gain or time constant, above 1 a negative delay.
    """

    gain: _HalfRange = DEFAULT_UNCERTAINTY["gain"]
    """[fraction] Relative half-range of the plant gain in the tuner's plant set."""
    time_constant: _HalfRange = DEFAULT_UNCERTAINTY["time_constant"]
    """[fraction] Relative half-range of the time constant."""
    delay: _DelayHalfRange = DEFAULT_UNCERTAINTY["delay"]
    """[fraction] Relative half-range of the dead time."""


class TuningTable(Table):
    """``[tuning]``: arguments of :func:`papercd.tune` for ``papercd tune`` (defaults are tune()'s)."""

    ms_max: _MsMax = _TUNE_DEFAULTS["ms_max"]
    """[-] Bound on the peak sensitivity Ms on every plant of the set."""
    objective: _Objective = _TUNE_DEFAULTS["objective"]
    """[-] `worst`: the largest IAE over the set; `mean`: the mean."""
    tv_max: PosReal | None = None
    """[input unit] Bound on the command's total variation on every plant; none: 4 times the least TV a monotone
    command needs on the lowest-gain plant."""
    budget: _Budget | None = _TUNE_DEFAULTS["budget"]
    """[-] Candidates simulated in all; none: tune()'s default, 400 per searched parameter (the budget grows with
    the dimension of the search)."""
    seed: Seed = _TUNE_DEFAULTS["seed"]
    """[-] Seed of the search (the result is deterministic for a seed)."""
    uncertainty: UncertaintyTable = Field(default_factory=UncertaintyTable)
    """The plant set: relative half-ranges (corners and centre)."""


# --------------------------------------------------------------- controller kinds
# Arguments every controller takes through the base class, given their own keys.
_COMMON = ("ts", "u_min", "u_max", "rate_limit", "model")


def controller_kinds() -> dict[str, type]:
    """Controller kinds the configuration accepts, ``{kind: class}`` (:data:`papercd.control.registry.CONTROLLERS`).

    Every :class:`~papercd.control.base.Controller` class that names its ``kind`` is
    registered when it is defined, so a kind defined after this module was
    imported is accepted too.
    """
    from ..control.registry import CONTROLLERS

    return dict(CONTROLLERS)


def _signature(cls: type) -> tuple[list[str], list[str]]:
    """``(accepted, required)`` keyword names of a controller constructor."""
    sig = inspect.signature(cls)
    accepted, required = [], []
    for p in sig.parameters.values():
        if p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
            continue
        accepted.append(p.name)
        if p.default is p.empty:
            required.append(p.name)
    return accepted, required


ParamValue = Union[bool, int, float, str, list[float]]


def _param_value(v: Any) -> Any:
    # the kind's constructor says which type each parameter takes (ControllerTable._kind_params)
    if isinstance(v, bool) or isinstance(v, str):
        return v
    if isinstance(v, (int, float)):
        return check_number(v) if isinstance(v, float) else v
    if isinstance(v, list):
        return check_param(v)
    raise ValueError(f"must be a number, a list of numbers, a string or a boolean (got {show(v)})")


class ControllerTable(Table):
    """``[controller]``: the kind, its sample time, limits, internal model and own parameters.

    Keys other than ``kind``, ``ts``, ``u_min``, ``u_max``, ``rate_limit`` and
    ``model`` are the kind's parameters, checked against its constructor.
    """

    kind: str
    """[-] Controller kind (see the per-kind tables)."""
    ts: PosReal | None = None
    """[s] Controller sample time, a whole multiple of `simulation.dt`; none: `simulation.dt`."""
    u_min: Param | None = None
    """[input unit] Lower command limit; none: unlimited."""
    u_max: Param | None = None
    """[input unit] Upper command limit (`> u_min`); none: unlimited."""
    rate_limit: PosParam | None = None
    """[input unit / s] Largest `|du/dt|` of the command; none: unlimited."""
    model: PlantTable | None = None
    """Internal model of a predictive controller (keys as `[plant]`); none: the `[plant]`."""
    params: dict[str, Annotated[ParamValue, BeforeValidator(_param_value)]] = Field(default_factory=dict)
    """The kind's own parameters."""

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        # Overrides the base check: unknown keys are the kind's parameters, checked below.
        if isinstance(data, BaseModel):
            return data
        if not isinstance(data, dict):
            raise PydanticCustomError("not_table", "must be a table (got {got})", {"got": show(data)})
        if "params" in data:
            raise PydanticCustomError("unknown_key", "unknown key {key!r}",
                                      {"key": "params", "allowed": "kind, ts, u_min, u_max, rate_limit, "
                                                                   "model and the kind's parameters"})
        fixed = {k: v for k, v in data.items() if k in cls.model_fields}
        fixed["params"] = {k: v for k, v in data.items() if k not in cls.model_fields}
        return fixed

    @model_validator(mode="after")
    def _kind_params(self) -> "ControllerTable":
        kinds = controller_kinds()
        if self.kind not in kinds:
            raise field_error("kind", f"unknown controller kind {self.kind!r} (allowed: {', '.join(sorted(kinds))})")
        accepted, required = _signature(kinds[self.kind])
        own = [a for a in accepted if a not in _COMMON]
        for key in self.params:
            if key not in own:
                raise field_error(key, f"unknown parameter for controller kind {self.kind!r} "
                                        f"(allowed: {', '.join(own + [c for c in _COMMON if c in accepted])})")
        for key in required:
            if key not in _COMMON and key not in self.params:
                raise field_error(key, f"required by controller kind {self.kind!r}")
        # The constructor's default says what a parameter takes: a flag (bool default), a name
        # (str default), else numbers. TOML has real types: true is no gain, 1 no flag.
        defaults = {p.name: p.default for p in inspect.signature(kinds[self.kind]).parameters.values()}
        for key, v in self.params.items():
            want = type(defaults.get(key)) if isinstance(defaults.get(key), (bool, str)) else float
            if want is bool and not isinstance(v, bool):
                raise field_error(key, f"must be true or false (got {show(v)})")
            if want is str and not isinstance(v, str):
                raise field_error(key, f"must be a string (got {show(v)})")
            if want is float and isinstance(v, (bool, str)):
                raise field_error(key, f"must be a number or a list of numbers (got {show(v)})")
        for key in ("u_min", "u_max", "rate_limit"):
            if getattr(self, key) is not None and key not in accepted:
                raise field_error(key, f"not accepted by controller kind {self.kind!r}")
        if self.model is not None and "model" not in accepted:
            raise field_error("model", f"controller kind {self.kind!r} has no internal model")
        return self

    def flat(self) -> dict[str, Any]:
        """The table as written in TOML (parameters beside the fixed keys)."""
        out = {"kind": self.kind}
        for k in ("ts", "u_min", "u_max", "rate_limit"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        out.update(self.params)
        if self.model is not None:
            out["model"] = self.model.model_dump()
        return out


# ------------------------------------------------------------------- the whole file
class SimulationConfig(Table):
    """A whole simulation configuration (see the module docstring)."""

    description: str | None = None
    """[-] Free text, copied into the outputs."""
    simulation: SimulationTable
    """Time grid."""
    plant: PlantTable
    """The process."""
    controller: ControllerTable
    """The controller."""
    setpoint: Annotated[Signal, BeforeValidator(_setpoint_in)] = Field(
        default_factory=lambda: StepSignal(type="step", time=0.0, size=1.0))
    """[output unit] A signal table (see Signals) or a bare number (a constant); default: a unit step at `t = 0`."""
    disturbance: Annotated[list[Signal], BeforeValidator(_signal_list_in)] = Field(default_factory=list)
    """[input unit] Input load disturbances `[[disturbance]]` (signal tables, summed, before the dead time)."""
    output_disturbance: Annotated[list[Signal], BeforeValidator(_signal_list_in)] = Field(default_factory=list)
    """[output unit] Output disturbances `[[output_disturbance]]` (signal tables, summed, added to the
    measurement)."""
    noise: NoiseTable | None = None
    """White measurement noise."""
    speed: Speed | None = None
    """[relative to nominal] Machine speed: a bare number `> 0` (constant), or a `[speed]` profile; none: 1."""
    metrics: MetricsTable | None = None
    """Metric windows and bands."""
    analysis: AnalysisTable | None = None
    """Grid of `papercd analyze`'s robustness map."""
    tuning: TuningTable | None = None
    """Options of `papercd tune`."""
    identification: dict[str, Any] | None = None
    """Where the plant came from (`papercd identify`: structure, 95 % intervals, fit statistics, residual
    tests); kept as written, used by no runner."""

    @model_validator(mode="after")
    def _cross(self) -> "SimulationConfig":
        sim = self.simulation
        span = sim.t_end - sim.t_start
        if span <= 0:
            raise field_error("simulation.t_end", f"must be > t_start = {sim.t_start!r} (got {sim.t_end!r})")
        n = round(span / sim.dt)
        if n < 1 or abs(n * sim.dt - span) > 1e-9 * max(1.0, span):
            raise field_error("simulation.t_end", f"t_end - t_start = {span!r} must be an integer multiple "
                                                   f"of simulation.dt = {sim.dt!r}")
        ts = self.controller.ts if self.controller.ts is not None else sim.dt
        ratio = ts / sim.dt
        m = round(ratio)
        if m < 1 or abs(ratio - m) > 1e-9 * max(1.0, ratio):
            raise field_error("controller.ts", f"must be a positive integer multiple of simulation.dt = "
                                                f"{sim.dt!r} (got {ts!r}, ratio {ratio:.6g})")
        if self.metrics is not None and self.metrics.windows is not None:
            tol = 1e-6 * sim.dt  # the metrics' own edge tolerance (papercd.sim.metrics)
            for i, (a, b) in enumerate(self.metrics.windows):
                if a < sim.t_start - tol or b > sim.t_end + tol:
                    # checked here, not after the run: a window outside the record fails every run
                    raise field_error(f"metrics.windows[{i}]", f"[{a!r}, {b!r}] lies outside the run "
                                       f"[{sim.t_start!r}, {sim.t_end!r}] (simulation.t_start, simulation.t_end)")
        self._check_batch()
        return self

    def _check_batch(self) -> None:
        """Per-loop lists must all have one length (the batch size)."""
        fields: list[tuple[str, Any]] = []
        for k in ("gain", "time_constant", "delay"):
            fields.append((f"plant.{k}", getattr(self.plant, k)))
            if self.controller.model is not None:
                fields.append((f"controller.model.{k}", getattr(self.controller.model, k)))
        for k in ("u_min", "u_max", "rate_limit"):
            fields.append((f"controller.{k}", getattr(self.controller, k)))
        fields += [(f"controller.{k}", v) for k, v in self.controller.params.items()]
        for name in ("disturbance", "output_disturbance"):
            for i, s in enumerate(getattr(self, name)):
                fields += [(f"{name}[{i}].{k}", v) for k, v in s.batch_fields().items()]
        fields += [(f"setpoint.{k}", v) for k, v in self.setpoint.batch_fields().items()]
        first: tuple[str, int] | None = None
        for path, v in fields:
            if isinstance(v, list) and len(v) > 1:
                if first is None:
                    first = (path, len(v))
                elif len(v) != first[1]:
                    raise field_error(path, f"has {len(v)} values but {first[0]} has {first[1]}: "
                                             "per-loop lists must all have the batch size (or one value)")


# ------------------------------------------------------------------------ public API
def load_config(path: str | Path) -> dict[str, Any]:
    """Read a TOML configuration file into a plain dict (not yet validated).

    Parameters
    ----------
    path : str or pathlib.Path
        The ``.toml`` file.

    Returns
    -------
    dict
        The parsed TOML.

    Raises
    ------
    ConfigError
        If the file is missing, unreadable or not valid TOML (one line, with line and column).
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(str(p), "file not found") from None
    except IsADirectoryError:
        raise ConfigError(str(p), "is a directory, not a TOML file") from None
    except OSError as exc:
        raise ConfigError(str(p), f"cannot read: {exc.strerror or exc}") from None
    try:
        # "utf-8-sig": a byte-order mark (as some Windows editors write) is read as nothing, not as text
        parsed = tomllib.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), f"TOML syntax error: {exc}") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise ConfigError(str(p), "nested too deeply (arrays or inline tables inside each other hundreds of "
                                  "levels deep)") from None
    if _depth(parsed) > _MAX_DEPTH:
        # every reader of a configuration (validation, hashing, a sweep's parameter tables) may recurse
        raise ConfigError(str(p), f"nested more than {_MAX_DEPTH} levels deep (tables, arrays and dotted keys)")
    return parsed


#: Deepest nesting a configuration may have; the deepest documented one has 4 levels.
_MAX_DEPTH = 32


def _depth(data: Any) -> int:
    """Nesting depth of parsed TOML, counted without recursion."""
    deepest, stack = 0, [(data, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if d > _MAX_DEPTH:
            break
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        stack.extend((c, d + 1) for c in children if isinstance(c, (dict, list)))
    return deepest


def validate_config(data: dict[str, Any] | SimulationConfig) -> SimulationConfig:
    """Validate a configuration dict.

    Parameters
    ----------
    data : dict or SimulationConfig
        Parsed TOML (see :func:`load_config`), or an already validated config.

    Returns
    -------
    SimulationConfig

    Raises
    ------
    ConfigError
        The first problem, as one line naming the field path (plus a count of any others).
    """
    return validate(SimulationConfig, data)


_LEADING_NAME = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\b\s*(.*)$")


def _constructor_error(prefix: str, exc: Exception, names: list[str]) -> ConfigError:
    """Turn a constructor's ``ValueError('ki must be ...')`` into ``controller.ki: must be ...``."""
    msg = str(exc).replace("\n", " ")
    m = _LEADING_NAME.match(msg)
    if m and m.group(1) in names:
        return ConfigError(f"{prefix}.{m.group(1)}", m.group(2))
    for name in names:
        # e.g. "u_min must be < u_max, ..." or "PI.__init__() got an unexpected keyword argument 'x'"
        if re.search(rf"\b{re.escape(name)}\b", msg):
            return ConfigError(f"{prefix}.{name}", msg)
    return ConfigError(prefix, msg)


def build_simulation(config: dict[str, Any] | SimulationConfig) -> dict[str, Any]:
    """Build the objects of a configuration: ``pc.simulate(**build_simulation(cfg))`` runs it.

    Parameters
    ----------
    config : dict or SimulationConfig
        Parsed TOML or a validated config.

    Returns
    -------
    dict
        ``plant`` (:class:`papercd.FOPDT`), ``controller``, and the keyword
        arguments of :func:`papercd.simulate`: ``t_end``, ``dt``, ``t_start``,
        ``setpoint``, ``disturbance``, ``output_disturbance``, ``noise``, ``speed``
        (``None`` where the config has none).

    Raises
    ------
    ConfigError
        Invalid configuration, including parameter checks of the constructors,
        reported with the field name.
    """
    cfg = validate_config(config)
    try:
        plant = cfg.plant.build()
    except (ValueError, TypeError) as exc:
        raise _constructor_error("plant", exc, ["gain", "time_constant", "delay"]) from None
    ctl = cfg.controller
    kinds = controller_kinds()
    cls = kinds[ctl.kind]
    accepted, _ = _signature(cls)
    params: dict[str, Any] = dict(ctl.params)
    params["ts"] = ctl.ts if ctl.ts is not None else cfg.simulation.dt
    for k in ("u_min", "u_max", "rate_limit"):
        if getattr(ctl, k) is not None:
            params[k] = getattr(ctl, k)
    if "model" in accepted:
        # The controller's internal model defaults to the nominal plant of the config.
        try:
            params["model"] = (ctl.model or cfg.plant).build()
        except (ValueError, TypeError) as exc:
            raise _constructor_error("controller.model", exc, ["gain", "time_constant", "delay"]) from None
    try:
        controller = cls(**params)
    except (ValueError, TypeError) as exc:
        raise _constructor_error("controller", exc, accepted) from None

    def signal(items: list[Any]) -> Any:
        if not items:
            return None
        total = items[0].build()
        for s in items[1:]:
            total = total + s.build()
        return total

    paths = {"setpoint": [cfg.setpoint], "disturbance": cfg.disturbance,
             "output_disturbance": cfg.output_disturbance}
    built: dict[str, Any] = {}
    for name, items in paths.items():
        try:
            built[name] = signal(items)
        except (ValueError, TypeError) as exc:
            raise ConfigError(name, str(exc)) from None
    speed = cfg.speed.build() if isinstance(cfg.speed, SpeedProfile) else cfg.speed
    return dict(plant=plant, controller=controller, t_end=cfg.simulation.t_end, dt=cfg.simulation.dt,
                t_start=cfg.simulation.t_start, noise=None if cfg.noise is None else cfg.noise.build(),
                speed=speed, **built)


def metrics_kwargs(config: dict[str, Any] | SimulationConfig) -> dict[str, Any]:
    """Keyword arguments of :meth:`papercd.SimResult.metrics` for a configuration.

    Windows come from ``[metrics]``; without them, the run is split at the first
    step disturbance inside it into ``tracking`` and ``disturbance`` windows (the
    paper's ``[0, 80)`` / ``[80, 160]`` for its protocol), or is one window
    ``all`` when there is none.
    """
    cfg = validate_config(config)
    m = cfg.metrics or MetricsTable()
    out: dict[str, Any] = {"band": m.band, "bound": m.bound, "ss_span": m.ss_span}
    if m.windows is not None:
        out["windows"] = [tuple(w) for w in m.windows]
        out["names"] = list(m.names) if m.names is not None else [f"w{i}" for i in range(len(m.windows))]
        return out
    t0, t1 = cfg.simulation.t_start, cfg.simulation.t_end
    steps = [s.time for s in cfg.disturbance + cfg.output_disturbance
             if isinstance(s, StepSignal) and t0 < s.time < t1]
    if steps:
        td = min(steps)
        out["windows"], out["names"] = [(t0, td), (td, t1)], ["tracking", "disturbance"]
    else:
        out["windows"], out["names"] = [(t0, t1)], ["all"]
    return out


def normalised_config(config: dict[str, Any] | SimulationConfig) -> dict[str, Any]:
    """The configuration with every default made explicit, ready for :func:`dump_toml`.

    Loading the result gives the same simulation: the controller's ``ts`` and
    (for predictor kinds) ``model``, and the metric windows, are written out.
    """
    cfg = validate_config(config)
    out: dict[str, Any] = {}
    if cfg.description is not None:
        out["description"] = cfg.description
    if isinstance(cfg.speed, float):
        out["speed"] = cfg.speed
    out["simulation"] = cfg.simulation.model_dump()
    out["plant"] = cfg.plant.model_dump()
    ctl = cfg.controller.flat()
    ts = cfg.controller.ts if cfg.controller.ts is not None else cfg.simulation.dt
    ctl = {"kind": ctl.pop("kind"), "ts": ts, **{k: v for k, v in ctl.items() if k != "ts"}}
    accepted, _ = _signature(controller_kinds()[cfg.controller.kind])
    if "model" in accepted and "model" not in ctl:
        ctl["model"] = cfg.plant.model_dump()
    out["controller"] = ctl
    out["setpoint"] = cfg.setpoint.model_dump(exclude_none=True)
    for name in ("disturbance", "output_disturbance"):
        if getattr(cfg, name):
            out[name] = [s.model_dump(exclude_none=True) for s in getattr(cfg, name)]
    if cfg.noise is not None:
        out["noise"] = cfg.noise.model_dump()
    if isinstance(cfg.speed, SpeedProfile):
        out["speed"] = cfg.speed.model_dump()
    mk = metrics_kwargs(cfg)
    out["metrics"] = {"windows": [list(w) for w in mk["windows"]], "names": mk["names"], "band": mk["band"],
                      "bound": mk["bound"], "ss_span": mk["ss_span"]}
    if cfg.identification is not None:
        out["identification"] = cfg.identification
    return out


# The TOML writer is the library's (papercd._toml), shared with papercd.ident's to_toml().
