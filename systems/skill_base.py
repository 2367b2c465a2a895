"""What every skill system shares: the measured ``state`` → ``velocity`` zero-order hold.

Every skill kind becomes a LeafSystem (``skill_system.skill_system`` picks it) with the input ``state`` (D, the *measured* state)
and the output ``velocity`` (D, ẋ in the skill's units), evaluated every 1/rate seconds
(``rate`` None: ``DEFAULT_RATE`` of the skill's kind, for every system class) and held
between updates (zero-order hold), plus ``condition`` (a vector, or an
``ImageRgba8U``) and ``obstacles`` inputs where the skill has them. Everything a system
remembers between updates is discrete state in the Context, so two Simulators over one
skill object never interfere. ``update_seconds`` (1) is the wall time of the last update.
A vector input or a result that is not finite, or a query's error, stops the simulation
with an error naming the time (``on_fault="raise"``), or latches the safe stop: a zero
``velocity`` and ``fault`` (1) = 1.0 until the Context is reset (``"stop"``,
``ncds_drake.systems.fault``).
"""

import time

import numpy as np
import torch
from pydrake.systems.framework import LeafSystem, PortDataType

from ncds_drake.errors import NCDSError
from ncds_drake.systems.fault import checked_mode, fault_error, port_problem, report_stop
from ncds_drake.validate import as_states

#: Default update rates [Hz] by skill kind (a latent query costs milliseconds).
DEFAULT_RATE = {"plain": 200.0, "latent": 100.0, "conditional": 100.0, "conditional-latent": 30.0, "modulated": 100.0}


def checked_rate(rate: float, name: str = "field rate") -> float:
    if not (np.isfinite(rate) and rate > 0):
        raise NCDSError(f"{name} must be a positive number of Hz, got {rate}")
    return float(rate)


def state_tensor(value, dim: int, dtype: torch.dtype) -> torch.Tensor:
    """One measured state as a fresh (1, dim) tensor with standard strides (``as_states`` adds
    the batch axis as a view, which torch.compile's guards would take for a new input layout)."""
    x, _ = as_states(value, dim, "state")
    return torch.from_numpy(x.copy()).to(dtype)


class SkillSystem(LeafSystem):
    """Base of the skill systems: the ``state`` → ``velocity`` zero-order hold (module docstring).

    A subclass declares its extra ports and discrete states, then calls ``declare_updates``;
    its ``query(context, x)`` returns {discrete state index: value} with the velocity's. x is
    the measured state as a (1, D) tensor in the skill's dtype, or, where ``numpy_state`` is
    set (the float64 fast queries), as a (1, D) float64 array.
    """

    numpy_state = False

    def __init__(self, skill, rate: float | None, on_fault: str = "raise"):
        super().__init__()
        self.skill = skill
        self.rate = checked_rate(DEFAULT_RATE[skill.kind] if rate is None else rate)
        self.on_fault = checked_mode(on_fault)
        self._state = self.DeclareVectorInputPort("state", skill.dim)
        self._velocity = self.DeclareDiscreteState(skill.dim)
        self._seconds = self.DeclareDiscreteState(1)
        self._fault = self.DeclareDiscreteState(1)

    def declare_updates(self) -> None:
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / self.rate, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclareStateOutputPort("velocity", self._velocity)
        self.DeclareStateOutputPort("update_seconds", self._seconds)
        self.DeclareStateOutputPort("fault", self._fault)

    def query(self, context, x: torch.Tensor) -> dict:
        raise NotImplementedError

    def _input_problem(self, context) -> str | None:
        for i in range(self.num_input_ports()):
            port = self.get_input_port(i)
            if port.get_data_type() == PortDataType.kVectorValued and port.HasValue(context):
                problem = port_problem(port, port.Eval(context))
                if problem is not None:
                    return problem
        return None

    def _update(self, context, discrete_state):
        if context.get_discrete_state(self._fault).GetAtIndex(0) > 0:
            return                                  # latched: the velocity stays zero
        start = time.perf_counter()
        try:
            problem = self._input_problem(context)
            if problem is not None:
                raise NCDSError(problem)
            measured = self._state.Eval(context)
            if self.numpy_state:
                x = as_states(measured, self.skill.dim, "state")[0]
            else:
                x = state_tensor(measured, self.skill.dim, self.skill.dtype)
            values = self.query(context, x)
            if not all(np.all(np.isfinite(v)) for v in values.values()):
                raise NCDSError("the skill's output is not finite")
        except NCDSError as exc:
            if self.on_fault == "raise":
                raise fault_error(self, context, str(exc)) from None
            report_stop(self, context, str(exc))
            discrete_state.get_mutable_vector(self._velocity).SetZero()
            discrete_state.get_mutable_vector(self._fault).SetAtIndex(0, 1.0)
            return
        for index, value in values.items():
            discrete_state.get_mutable_vector(index).SetFromVector(value)
        discrete_state.get_mutable_vector(self._seconds).SetAtIndex(0, time.perf_counter() - start)
