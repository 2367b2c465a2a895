"""What the Panda's torque controllers share: the finger PD, effort-limit clipping that is
never silent (a ``saturated`` output), and NaN checks on every input port."""

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer


def index_of(indices) -> slice | np.ndarray:
    """Contiguous indices as a slice (indexing gives a view, no copy), others as they are."""
    indices = np.asarray(indices, dtype=int)
    if len(indices) and np.array_equal(indices, np.arange(indices[0], indices[0] + len(indices))):
        return slice(int(indices[0]), int(indices[0]) + len(indices))
    return indices


def selected_rows(B: np.ndarray) -> np.ndarray | None:
    """The rows i_k of a 0/1 selection matrix (column k is e_{i_k}), so Bᵀτ = τ[i]; None if
    B is not one."""
    rows = np.argmax(B, axis=0)
    selection = np.zeros_like(B)
    selection[rows, np.arange(B.shape[1])] = 1.0
    return rows if np.array_equal(B, selection) else None


class TorqueCommandSystem(LeafSystem):
    """Base of the controllers: a subclass computes τ (all generalized forces) in
    ``_tau(context)`` and calls ``_declare_command`` once its input ports exist. The clipped
    actuation goes to ``torque``; ``saturated`` is 1.0 whenever some actuator was clipped."""

    def _declare_command(self, plant, ports: list, description: str) -> None:
        self._B = plant.MakeActuationMatrix()  # nv × nu selection matrix
        rows = selected_rows(self._B)
        self._actuated = index_of(rows) if rows is not None else None
        self._effort_limit = np.array([plant.get_joint_actuator(index).effort_limit()
                                       for index in plant.GetJointActuatorIndices()])
        self._lower_limit = -self._effort_limit
        nu = plant.num_actuated_dofs()
        inputs = {self.input_port_ticket(port.get_index()) for port in ports}
        self._command = self.DeclareCacheEntry(
            f"{description} (clipped torque, saturated flag)",
            ValueProducer(allocate=lambda: AbstractValue.Make((np.zeros(nu), False)), calc=self._CalcCommand),
            prerequisites_of_calc=inputs)
        self.DeclareVectorOutputPort("torque", nu, self._CalcTorque, prerequisites_of_calc=inputs)
        self.DeclareVectorOutputPort("saturated", 1, self._CalcSaturated, prerequisites_of_calc=inputs)

    def _finite_input(self, port, value):
        # A finite sum is the cheap test (one reduction); only a sum that is not finite (a NaN,
        # an inf, or an overflow of large finite values) needs the entrywise check.
        if not math.isfinite(value.sum()) and not np.all(np.isfinite(value)):
            raise RuntimeError(f"{type(self).__name__}: input port '{port.get_name()}' holds NaN or inf: "
                               f"{np.array2string(np.asarray(value), precision=4)}")
        return value

    @staticmethod
    def finger_torque(q, v, tau_g, finger_q, finger_v, q_nominal, stiffness: float, damping: float):
        """PD holding the fingers at their nominal opening, plus their gravity compensation."""
        return stiffness * (q_nominal - q[finger_q]) - damping * v[finger_v] + tau_g[finger_v]

    def _CalcCommand(self, context, value):
        tau = self._tau(context)
        u = tau[self._actuated] if self._actuated is not None else self._B.T @ tau
        u_clipped = u.clip(self._lower_limit, self._effort_limit)
        value.set_value((u_clipped, bool((u_clipped != u).any())))

    def _CalcTorque(self, context, output: BasicVector):
        output.SetFromVector(self._command.Eval(context)[0])

    def _CalcSaturated(self, context, output: BasicVector):
        output.SetAtIndex(0, 1.0 if self._command.Eval(context)[1] else 0.0)
