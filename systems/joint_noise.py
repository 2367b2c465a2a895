"""Joint measurement noise: the plant state as a robot's encoders would report it.

q̃ = q + σ_q w_q, ṽ = v + σ_v w_v, with w ~ N(0, I) drawn afresh every ``period`` seconds and
held in between (Drake's ``RandomSource``, a zero-order hold of white noise). The draws come
from the Context's random state, so a run is reproducible from its seed
(:meth:`JointMeasurementNoise.seed`) and two runs with different seeds see different noise.
"""

import numpy as np
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, Gain, RandomSource

from ncds_drake.errors import NCDSError

#: The Panda's joint position noise [rad] (encoder-level) and the velocity noise [rad/s] of its
#: filtered joint velocity estimate, as assumed by the robustness campaign.
PANDA_SIGMA_Q = 1e-4
PANDA_SIGMA_V = 1e-3


class JointMeasurementNoise(Diagram):
    """Adds Gaussian noise to a plant state [q; v].

    .. pydrake_system::

        name: JointMeasurementNoise
        input_ports:
        - state
        output_ports:
        - measured_state

    ``sigma_q`` (nq values or one) and ``sigma_v`` (nv or one) are the standard deviations.
    """

    def __init__(self, nq: int, nv: int, sigma_q=PANDA_SIGMA_Q, sigma_v=PANDA_SIGMA_V, period: float = 1e-3):
        super().__init__()
        sigma = np.concatenate([np.broadcast_to(np.asarray(sigma_q, dtype=float), (nq,)),
                                np.broadcast_to(np.asarray(sigma_v, dtype=float), (nv,))])
        if not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
            raise NCDSError(f"joint noise standard deviations must be finite and >= 0, got {sigma_q}, {sigma_v}")
        if not (np.isfinite(period) and period > 0):
            raise NCDSError(f"the noise period must be a positive number of seconds, got {period}")
        n = nq + nv
        builder = DiagramBuilder()
        source = builder.AddNamedSystem("white_noise", RandomSource(RandomDistribution.kGaussian, n, period))
        scale = builder.AddNamedSystem("sigma", Gain(sigma))
        add = builder.AddNamedSystem("add", Adder(2, n))
        builder.Connect(source.get_output_port(), scale.get_input_port())
        builder.Connect(scale.get_output_port(), add.get_input_port(1))
        builder.ExportInput(add.get_input_port(0), "state")
        builder.ExportOutput(add.get_output_port(), "measured_state")
        builder.BuildInto(self)
        self.sigma = sigma

    def seed(self, root_context, seed: int) -> None:
        """Draw this system's noise from ``seed`` in the Diagram Context ``root_context``."""
        self.SetRandomContext(self.GetMyMutableContextFromRoot(root_context), RandomGenerator(int(seed)))
