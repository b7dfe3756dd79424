"""What every CD controller is, and the CD controller kinds by name.

A CD controller runs once per scan (``ts`` = scan time): it reads the
separated CD profile (bins, zero mean) and returns an actuator profile that
honours every limit. :class:`CDController` is that interface, as a
:class:`typing.Protocol`: :func:`papercd.simulate_cd` runs anything that has it.

A CD controller *kind* is a name (``kind = "mpadrc"`` in ``papercd cd``'s
``[control]`` table) and a design function that builds the controller for a
process::

    @cd_kind("my_kind")
    def design(process, limits, scan_time, *, filter_factor, my_option=1.0):
        ...
        return controller, {"my_option": my_option}   # the controller and what to report about it

The design function's keyword arguments after ``filter_factor`` are the
kind's options (keys of the ``[control]`` table); one module with a class and
its design function adds a kind.
"""

from __future__ import annotations

import inspect
import re
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

__all__ = ["CDController", "CD_KINDS", "cd_kind", "cd_kinds", "design_cd", "cd_kind_options", "cd_kind_multi_beam"]


@runtime_checkable
class CDController(Protocol):
    """The interface of a CD controller (:class:`~papercd.control.cd.DecentralisedCD`,
    :class:`~papercd.control.cd.SteadyStateCDMPC`, or a class of your own).

    Attributes
    ----------
    ts : float
        Update interval: the scan time.
    last_u : numpy.ndarray
        The actuator profile last returned (or the reset profile).
    """

    ts: float

    def reset(self, u0: Any = 0.0) -> None:
        """Start again from the actuator profile ``u0`` (a number or one value per zone)."""

    def step(self, cd_profile: Any) -> np.ndarray:
        """One scan: the separated CD profile (bins) in, the actuator profile (zones) out."""

    @property
    def last_u(self) -> np.ndarray:
        """The actuator profile last returned."""

    def describe(self) -> dict[str, Any]:
        """Plain-data description (kind, parameters) for summaries."""


#: kind name -> design function ``design(process, limits, scan_time, *, filter_factor, **options)``
CD_KINDS: dict[str, Callable[..., tuple[Any, dict[str, Any]]]] = {}

_KIND = re.compile(r"[a-z][a-z0-9_]*")
#: arguments every design function receives; the rest of its keywords are the kind's options
_COMMON = ("process", "limits", "scan_time", "filter_factor")


def cd_kind(name: str, *, multi_beam: bool = False,
            search_space: dict[str, list[Any]] | None = None) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Register a design function as the CD controller kind ``name`` (a decorator).

    Parameters
    ----------
    name : str
        Lower-case name (letters, digits, ``_``).
    multi_beam : bool
        The kind controls several actuator beams on one profile
        (:class:`~papercd.plant.cd.MultiBeamCDProcess`, one limits object per
        beam); otherwise it is refused for such a process (:func:`design_cd`).
    search_space : dict, optional
        Options of the kind and the values a robust tuning tries
        (:func:`papercd.tuning.cd_tuning.tune_cd`), in order: for a kind
        whose values run from aggressive to cautious the tuner may stop at the
        first that meets its target. Stored as ``design.search_space``.

    Returns
    -------
    callable
        The decorator; it returns the function unchanged.

    Raises
    ------
    ValueError
        If ``name`` is not a lower-case name, is taken by another function, or the
        function does not take ``process, limits, scan_time, *, filter_factor``.
    """
    if not isinstance(name, str) or not _KIND.fullmatch(name):
        raise ValueError(f"a CD kind must be a lower-case name (letters, digits, _), got {name!r}")

    def register(design: Callable[..., Any]) -> Callable[..., Any]:
        params = list(inspect.signature(design).parameters)
        if params[:4] != list(_COMMON):
            raise ValueError(f"the design function of CD kind {name!r} must take (process, limits, scan_time, *, "
                             f"filter_factor, ...options), got ({', '.join(params)})")
        old = CD_KINDS.get(name)
        if old is not None and (old.__module__, old.__qualname__) != (design.__module__, design.__qualname__):
            raise ValueError(f"CD kind {name!r} is already registered for {old.__module__}.{old.__qualname__}")
        design.multi_beam = bool(multi_beam)
        design.search_space = {k: list(v) for k, v in (search_space or {}).items()}
        unknown = set(design.search_space) - set(params)
        if unknown:
            raise ValueError(f"the search space of CD kind {name!r} names {sorted(unknown)}, which are not "
                             "options of its design function")
        CD_KINDS[name] = design
        return design

    return register


def cd_kinds() -> dict[str, Callable[..., Any]]:
    """The registered CD controller kinds, ``{name: design function}``."""
    return dict(CD_KINDS)


def cd_kind_options(name: str) -> dict[str, Any]:
    """The options of CD kind ``name`` and their defaults (``inspect.Parameter.empty``: required).

    Raises
    ------
    ValueError
        If ``name`` is not a registered kind; the message lists the kinds.
    """
    design = _design(name)
    return {p.name: p.default for p in inspect.signature(design).parameters.values() if p.name not in _COMMON}


def cd_kind_multi_beam(name: str) -> bool:
    """Whether CD kind ``name`` controls several actuator beams (:func:`cd_kind`'s ``multi_beam``)."""
    return bool(getattr(_design(name), "multi_beam", False))


def _design(name: str) -> Callable[..., Any]:
    try:
        return CD_KINDS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown CD controller kind {name!r} (allowed: {', '.join(sorted(CD_KINDS))})") from None


def design_cd(name: str, process: Any, limits: Any, scan_time: float, *, filter_factor: float,
              **options: Any) -> tuple[Any, dict[str, Any]]:
    """Build the CD controller of kind ``name`` for a process.

    Parameters
    ----------
    name : str
        A registered kind (:data:`CD_KINDS`).
    process : CDProcess
        The process; a design reads the controller's side of it (``G_model``,
        ``model_map``, ``dynamics``), never the true map.
    limits : ActuatorLimits
        The actuator limits.
    scan_time : float
        The controller's update interval.
    filter_factor : float
        The MD/CD separation's exponential filter factor (part of the measurement the
        controller sees).
    **options
        The kind's options (:func:`cd_kind_options`); unknown ones are refused.

    Returns
    -------
    controller : CDController or None
        ``None`` for an open-loop kind.
    info : dict
        What the design chose (``kind`` first), for summaries.
    """
    design = _design(name)
    n_beams = len(getattr(process, "beam_sizes", (1,)))
    if n_beams > 1 and not getattr(design, "multi_beam", False):
        multi = sorted(k for k, f in CD_KINDS.items() if getattr(f, "multi_beam", False))
        raise ValueError(f"CD kind {name!r} controls one actuator beam, the process has {n_beams} "
                         f"(kinds for several beams: {', '.join(multi) or 'none'})")
    allowed = cd_kind_options(name)
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise TypeError(f"CD kind {name!r} got unknown option(s) {', '.join(unknown)} "
                        f"(allowed: {', '.join(allowed) or 'none'})")
    controller, info = design(process, limits, scan_time, filter_factor=filter_factor, **options)
    return controller, {"kind": name, **info}


@cd_kind("none")
def _open_loop(process: Any, limits: Any, scan_time: float, *, filter_factor: float) -> tuple[None, dict]:
    """No controller: the actuators hold their start profile."""
    return None, {}
