"""CD control: actuator limits, bins-to-zones mapping, per-zone control, a CD-MPC baseline, and their tuning.

A CD controller runs once per scan (``ts`` = scan time). It reads the
separated CD profile (bins, zero mean), maps it to zones with the
*controller's* map and returns an actuator profile that honours every limit
(:class:`CDController`). One module per concept:

* :mod:`~papercd.control.cd.limits` -- :class:`ActuatorLimits` and
  :class:`ConstraintProjector` (range, move, neighbour differences; a QP by
  OSQP when a clip is not enough);
* :mod:`~papercd.control.cd.mapping` -- :class:`ZoneMapper` (the
  controllable-subspace filter and the bins-to-zones map);
* :mod:`~papercd.control.cd.zone_model` -- the per-zone model a zone
  controller is designed on (scan-path and filter delays included);
* :mod:`~papercd.control.cd.zone_tuning` -- SIMC PI and a stated robust
  tuning procedure for M-PADRC at scan rate;
* :mod:`~papercd.control.cd.decentralised` -- :class:`DecentralisedCD`, one
  SISO controller per zone on the batch axis (kinds ``"mpadrc"`` and ``"pi"``);
* :mod:`~papercd.control.cd.steady_state_mpc` -- :class:`SteadyStateCDMPC`,
  the industrial-style steady-state QP (kind ``"qp"``);
* :mod:`~papercd.control.cd.mpc` -- :class:`CDMPC`, the dynamic CD-MPC over
  one or several beams, OSQP every scan (kind ``"mpc"``);
* :mod:`~papercd.control.cd.steady_state` -- :class:`SteadyStateProblem`, the
  steady state of a set of beams (best achievable, or under a tuning);
* :mod:`~papercd.control.cd.base` -- the :class:`CDController` protocol and
  the kinds by name (:func:`cd_kind`): a new CD controller is one module with
  its class and its design function.
"""

from .base import CD_KINDS, CDController, cd_kind, cd_kind_multi_beam, cd_kind_options, cd_kinds, design_cd
from .decentralised import DecentralisedCD, design_decentralised_mpadrc, design_decentralised_pi
from .limits import ActuatorLimits, ConstraintProjector
from .mapping import MAPPING_MODES, ZoneMapper
from .mpc import CDMPC, design_cd_mpc, mpc_zone_model
from .steady_state import SteadyState, SteadyStateProblem
from .steady_state_mpc import SteadyStateCDMPC, design_steady_state_mpc
from .zone_model import measurement_delay, whole_scan_delay, zone_model
from .zone_tuning import design_zone_mpadrc, scan_loop_response, simc_zone_pi, tune_zone_mpadrc

__all__ = [
    "ActuatorLimits",
    "ConstraintProjector",
    "ZoneMapper",
    "DecentralisedCD",
    "SteadyStateCDMPC",
    "CDMPC",
    "SteadyStateProblem",
    "SteadyState",
    "mpc_zone_model",
    "design_cd_mpc",
    "cd_kind_multi_beam",
    "zone_model",
    "measurement_delay",
    "whole_scan_delay",
    "simc_zone_pi",
    "design_zone_mpadrc",
    "tune_zone_mpadrc",
    "scan_loop_response",
    "MAPPING_MODES",
    "CDController",
    "CD_KINDS",
    "cd_kind",
    "cd_kinds",
    "cd_kind_options",
    "design_cd",
    "design_decentralised_mpadrc",
    "design_decentralised_pi",
    "design_steady_state_mpc",
]
