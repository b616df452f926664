"""The lever + contact pass of the fast tier: dense, event-driven and quasi-static.

Public entry points: :func:`lever_pass` (all steppings, threads), :func:`lever_pass_distributed`
(time slices on Dask), and the replay model and states they share
(:func:`reduced_contact_stage`, :func:`replay_scanner_states`; :class:`LeverReplay`, the serial
replay that the event-driven and quasi-static passes step).

Modules, from the bottom up: ``window_models`` (per-window models), ``replay`` (contact
model, scanner replay states, :class:`LeverReplay`, time slices), ``events`` (contact stepped near edges),
``quasistatic`` (static contact equilibrium, checked on stepped windows), ``passes``
(the :func:`lever_pass` dispatcher and the dense pass), ``distributed``.
"""

from twin.sim.lever.distributed import lever_pass_distributed
from twin.sim.lever.passes import STEPPINGS, LeverPassResult, lever_pass
from twin.sim.lever.replay import REACH_MARGIN_UM, LeverReplay, reduced_contact_stage, replay_scanner_states, slice_plan

__all__ = [
    "lever_pass",
    "lever_pass_distributed",
    "LeverPassResult",
    "STEPPINGS",
    "LeverReplay",
    "reduced_contact_stage",
    "replay_scanner_states",
    "slice_plan",
    "REACH_MARGIN_UM",
]
