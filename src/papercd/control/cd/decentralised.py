"""Decentralised CD control: one SISO controller per zone, on the controller's batch axis.

Each zone's controller sees its mapped profile value; the neighbours' effect
is part of what an ADRC's ESO estimates as total disturbance. The zone axis is
the controller's batch axis, so this is the same code as a single loop.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..._validation import as_param
from ..base import Controller
from .base import cd_kind
from .limits import ActuatorLimits, ConstraintProjector
from .mapping import ZoneMapper

__all__ = ["DecentralisedCD", "design_decentralised_mpadrc", "design_decentralised_pi"]


class DecentralisedCD:
    """One SISO controller per zone on the mapped CD profile, with the beam's limits.

    Parameters
    ----------
    zone_controller : Controller
        Any papercd controller with batch size 1 or ``N`` (its batch axis is
        the zone axis), ``ts`` = the scan time.
    mapper : ZoneMapper
        Bins to zones (the controller's map, the controllable subspace).
    limits : ActuatorLimits, optional
        Beam limits; the controller's requested profile is projected onto
        them every interval *before* its observers and internal models are
        updated, so they see the applied profile (anti-windup across zones).
    target : array_like (M,), optional
        Target CD profile (default flat: zero deviation).
    project_moves : bool
        Keep each requested move inside the controllable actuator subspace
        (``mapper.move_projection``) before the limits, so the actuator
        profile never gains components the controller cannot see (only the
        limits can put some there): no feedback acts on those. With the
        actuator-average mode kept (``ZoneMapper(control_mean=True)``) and no
        projection, picketing grows steadily (``tests/test_cd_control.py``);
        either measure alone stops it.

    Notes
    -----
    :class:`~papercd.control.base.Controller` limits each loop on its own
    (range, rate) inside ``step_array`` and then commits the limited command.
    Neighbour limits couple the zones, so this class installs a joint
    limiter on the zone controller (:meth:`Controller.set_limit_hook
    <papercd.control.base.Controller.set_limit_hook>`): move projection, the
    controller's own limiting, then :class:`ConstraintProjector`; the result
    is what the controller commits, so its observers and internal models see
    the applied profile.
    """

    def __init__(self, zone_controller: Controller, mapper: ZoneMapper, limits: ActuatorLimits | None = None, *,
                 target: Any = None, project_moves: bool = True) -> None:
        self.project_moves = bool(project_moves)
        if not isinstance(zone_controller, Controller):
            raise TypeError(f"zone_controller must be a papercd Controller, got {type(zone_controller).__name__}")
        if not isinstance(mapper, ZoneMapper):
            raise TypeError(f"mapper must be a ZoneMapper, got {type(mapper).__name__}")
        n = mapper.matrix.shape[0]
        if zone_controller.batch_size not in (1, n):
            raise ValueError(f"zone_controller has batch size {zone_controller.batch_size}, the beam has {n} zones")
        self.n_zones = n
        self.controller = zone_controller
        self.mapper = mapper
        self.limits = limits if limits is not None else ActuatorLimits()
        self.projector = ConstraintProjector(self.limits, n)
        m = mapper.matrix.shape[1]
        self.target = np.zeros(m) if target is None else np.asarray(target, dtype=float)
        if self.target.shape != (m,):
            raise ValueError(f"target must have shape ({m},), got {self.target.shape}")
        zone_controller.set_limit_hook(self._limit)  # joint projection (see Notes)
        self.reset()

    @property
    def ts(self) -> float:
        """Control interval (the scan time)."""
        return self.controller.ts

    def reset(self, u0: Any = 0.0) -> None:
        """Start again from the feasible actuator profile ``u0``."""
        u0 = np.broadcast_to(as_param("u0", u0), (self.n_zones,)).astype(float)
        viol = self.limits.max_violation(u0)
        if viol > 0:
            raise ValueError(f"the initial actuator profile u0 violates the limits by {viol:g}")
        self.controller.u0 = u0
        self.controller.reset(batch_size=self.n_zones)
        self._u_prev = u0.copy()
        self.last_zone_measurement = np.full(self.n_zones, np.nan)

    @property
    def last_u(self) -> np.ndarray:
        """The actuator profile applied last (``u0`` before the first step)."""
        return self._u_prev.copy()

    def _limit(self, u_raw: np.ndarray, own_limit) -> np.ndarray:
        if self.project_moves:
            du = np.where(np.isfinite(u_raw), u_raw - self._u_prev, 0.0)
            u_raw = self._u_prev + self.mapper.move_projection @ du
        return self.projector.project(own_limit(u_raw), self._u_prev)

    def step(self, cd_profile: Any) -> np.ndarray:
        """One scan: the separated CD profile (M,) in, the applied actuator profile (N,) out."""
        yz = self.mapper(np.asarray(cd_profile, dtype=float) - self.target)
        self.last_zone_measurement = yz
        u = self.controller.step_array(0.0, yz).copy()
        self._u_prev = u
        return u

    def set_manual(self, u: Any) -> None:
        """Manual: the actuator profile follows ``u`` (through the beam's limits) while the observers track."""
        self.controller.set_manual(np.broadcast_to(as_param("u", u), (self.n_zones,)))

    def set_auto(self) -> None:
        """Back to automatic without a bump (the zone controller's bumpless transfer)."""
        self.controller.set_auto()

    @property
    def manual(self) -> bool:
        """Whether the beam is in manual."""
        return self.controller.manual

    def state(self, *, arrays: bool = False) -> dict[str, Any]:
        """Everything needed to continue exactly: zone controller, applied profile, projector warm start.

        ``arrays`` is the zone controller's (:meth:`Controller.state`): its entries as numpy copies
        rather than JSON data, which a checkpoint writer encodes far faster.
        """
        return {"controller": self.controller.state(arrays=arrays), "u_prev": self._u_prev.copy(),
                "last_zone_measurement": self.last_zone_measurement.copy(), "projector": self.projector.state(),
                "cls": type(self).__name__, "n_zones": self.n_zones}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state` of a controller built the same way."""
        if state.get("cls") != type(self).__name__ or state.get("n_zones") != self.n_zones:
            raise ValueError(f"state is of a {state.get('cls')} with {state.get('n_zones')} zones, not of this "
                             f"{type(self).__name__} with {self.n_zones} zones")
        self.controller.load_state(state["controller"])
        self._u_prev = np.array(state["u_prev"], dtype=float)
        self.last_zone_measurement = np.array(state["last_zone_measurement"], dtype=float)
        self.projector.load_state(state["projector"])

    def describe(self) -> dict[str, Any]:
        """Controller, mapping and limits as plain values."""
        return {"kind": f"decentralised {type(self.controller).__name__}", "mapping": self.mapper.mode,
                "cutoff": self.mapper.cutoff, "rank": self.mapper.rank, "project_moves": self.project_moves,
                "limits": self.limits.to_dict(),
                "controller": repr(self.controller)}


# --------------------------------------------------------------------------- the kinds "mpadrc" and "pi"
def _mapper(process: Any, mapping: str, cutoff: float) -> tuple[ZoneMapper, dict[str, Any]]:
    mapper = ZoneMapper(process.G_model, process.model_map, mode=mapping, cutoff=cutoff,
                        padding=process.model_padding)
    gains = mapper.mode_gains().real
    return mapper, dict(mapping=mapping, rank=mapper.rank, mode_gains=[float(np.min(gains)), float(np.max(gains))])


@cd_kind("mpadrc", search_space={"ms_max": [2.2, 2.0, 1.8, 1.6, 1.5, 1.4, 1.3, 1.2, 1.1]})
def design_decentralised_mpadrc(process: Any, limits: ActuatorLimits, scan_time: float, *, filter_factor: float,
                                mapping: str = "average", cutoff: float = 0.8, scan_delay: str = "per_zone",
                                project_moves: bool = True, feedback: str = "filtered", ms_max: float = 1.6,
                                wc_ts: float | None = None, wo_wc: float | None = None, pm: float | None = None,
                                tf_ts: float | None = None, b0_factor: float | None = None
                                ) -> tuple[DecentralisedCD, dict[str, Any]]:
    """One M-PADRC per zone: tuned by :func:`~papercd.control.cd.design_zone_mpadrc`, or explicitly.

    Parameters
    ----------
    process : CDProcess
        The process (its model side).
    limits : ActuatorLimits
        The actuator limits.
    scan_time : float
        Update interval.
    filter_factor : float
        The separation filter's factor.
    mapping, cutoff : str, float
        :class:`~papercd.control.cd.ZoneMapper`'s mode and cutoff.
    scan_delay : {"per_zone", "uniform"}
        How the zone models count the scan path's delay (:func:`~papercd.control.cd.zone_model`).
    project_moves : bool
        See :class:`DecentralisedCD`.
    feedback : {"filtered", "weighted"}
        The M-PADRC reading.
    ms_max : float
        Peak-sensitivity bound of the robust procedure.
    wc_ts, wo_wc, pm, tf_ts, b0_factor : float, optional
        All five: explicit normalised tuning (``wc = wc_ts / ts``, ``wo = wo_wc wc``,
        ``tf = tf_ts ts``, ``b0 = b0_factor K / ts``) instead of the procedure.
    Returns
    -------
    DecentralisedCD, dict
    """
    from ..mpadrc import MPADRC
    from .zone_model import zone_model
    from .zone_tuning import design_zone_mpadrc

    dyn, s = process.dynamics, scan_time
    mapper, info = _mapper(process, mapping, cutoff)
    if wc_ts is not None:
        model = zone_model(dyn, mapper, process.model_map, s, filter_factor=filter_factor, scan_delay=scan_delay,
                           whole_scans=True)
        zc = MPADRC(b0=b0_factor * model.gain / s, wc=wc_ts / s, wo=wo_wc * wc_ts / s, model=model, pm=pm,
                    tf=tf_ts * s, ts=s, feedback=feedback)
        info.update(tuning="explicit", wc_ts=wc_ts, wo_wc=wo_wc, pm=pm, tf_ts=tf_ts, b0_factor=b0_factor)
    else:
        zc, tinfo = design_zone_mpadrc(dyn, mapper, process.model_map, s, filter_factor=filter_factor,
                                       scan_delay=scan_delay, ms_max=ms_max, feedback=feedback)
        info.update(tuning="robust procedure", **tinfo)
    return DecentralisedCD(zc, mapper, limits, project_moves=project_moves), info


@cd_kind("pi", search_space={"tau_c_factor": [0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0, 5.6, 8.0, 11.0,
                                              16.0]})
def design_decentralised_pi(process: Any, limits: ActuatorLimits, scan_time: float, *, filter_factor: float,
                            mapping: str = "average", cutoff: float = 0.8, scan_delay: str = "per_zone",
                            project_moves: bool = True, tau_c: float | None = None,
                            tau_c_factor: float | None = None) -> tuple[DecentralisedCD, dict[str, Any]]:
    """One SIMC PI per zone (:func:`~papercd.control.cd.simc_zone_pi`) on the zone models.

    Parameters
    ----------
    process, limits, scan_time, filter_factor, mapping, cutoff, scan_delay, project_moves
        As :func:`design_decentralised_mpadrc`.
    tau_c : float, optional
        SIMC closed-loop time constant (default: the zone model's delay).
    tau_c_factor : float, optional
        SIMC closed-loop time constant as a multiple of each zone model's delay
        (with its half sample), instead of ``tau_c`` (the robust tuning's
        search space).

    Returns
    -------
    DecentralisedCD, dict
    """
    from .zone_model import zone_model
    from .zone_tuning import simc_zone_pi

    if tau_c is not None and tau_c_factor is not None:
        raise ValueError("give tau_c or tau_c_factor, not both")
    if tau_c_factor is not None and not (np.isfinite(tau_c_factor) and tau_c_factor > 0):
        raise ValueError(f"tau_c_factor must be a finite number > 0, got {tau_c_factor!r}")
    mapper, info = _mapper(process, mapping, cutoff)
    model = zone_model(process.dynamics, mapper, process.model_map, scan_time, filter_factor=filter_factor,
                       scan_delay=scan_delay)
    if tau_c_factor is not None:
        tau_c = tau_c_factor * (model.delay + 0.5 * scan_time)  # SIMC's theta (sampled)
    zc = simc_zone_pi(model, scan_time, tau_c=tau_c)
    info.update(kp=[float(zc.kp.min()), float(zc.kp.max())], ki=[float(zc.ki.min()), float(zc.ki.max())],
                model_delay=[float(model.delay.min()), float(model.delay.max())])
    return DecentralisedCD(zc, mapper, limits, project_moves=project_moves), info
