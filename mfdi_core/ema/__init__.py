"""EMA models: high-fidelity and low-fidelity simulators of a BLDC electromechanical actuator.

Public API (other rooms code against these names):

* :func:`simulate`, :func:`simulate_batch`, :class:`SimulationResult`, :data:`MODEL_VERSION`
* fault vector: :mod:`mfdi_core.ema.faults` (``FAULT_NAMES``, ``validate_fault_vector``, …)
* parameters: :mod:`mfdi_core.ema.params` (``EMAParameters``, ``default_parameters``, …)
* manoeuvres: :mod:`mfdi_core.ema.manoeuvre` (``Manoeuvre``, ``get_manoeuvre``, …)

Models: docs/models.md (§1 fault mapping and §2 parameters are a contract).
"""
from mfdi_core.ema.faults import (
                                  FAULT_NAMES,
                                  N_FAULTS,
                                  physical_parameters,
                                  validate_fault_batch,
                                  validate_fault_vector,
)
from mfdi_core.ema.manoeuvre import Manoeuvre, get_manoeuvre, list_manoeuvres
from mfdi_core.ema.params import EMAParameters, default_parameters, parameter_hash
from mfdi_core.ema.simulation import (
                                  FIDELITIES,
                                  MODEL_VERSION,
                                  SimulationResult,
                                  realisation_state,
                                  simulate,
                                  simulate_batch,
)

__all__ = [
    "FAULT_NAMES", "N_FAULTS", "FIDELITIES", "MODEL_VERSION", "EMAParameters", "Manoeuvre",
    "SimulationResult", "default_parameters", "get_manoeuvre", "list_manoeuvres",
    "parameter_hash", "physical_parameters", "realisation_state", "simulate", "simulate_batch",
    "validate_fault_batch", "validate_fault_vector",
]
