"""A conditional skill as a Drake system: measured state and a condition port → velocity.

The condition port carries the raw task variable: a vector (R entries), a task label
(1 entry, an integer value) or, for an image-conditioned skill, the camera's RGBA image
(``ImageRgba8U``, e.g. an ``RgbdSensor``'s ``color_image``), which is encoded by the
skill's frozen backbone and trained head every period (paper Fig. architecture, block C).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from ncds_drake.conditional_skill import ConditionalSkill
from ncds_drake.errors import NCDSError

HOLDS = ("live", "first")


def rgb_of(image: ImageRgba8U) -> np.ndarray:
    """The (H, W, 3) uint8 RGB array of a Drake RGBA image."""
    return np.ascontiguousarray(np.asarray(image.data)[..., :3])


class ConditionalSkillSystem(LeafSystem):
    """ẋ = f(x; ϖ) of a :class:`~ncds_drake.conditional_skill.ConditionalSkill`, every 1/rate s.

    .. pydrake_system::

        name: ConditionalSkillSystem
        input_ports:
        - state
        - condition
        output_ports:
        - velocity
        - task_probabilities
        - equilibrium

    ``state`` (D) is the measured skill state; ``condition`` is a vector port (R, or 1 for a
    label) or an abstract ``ImageRgba8U`` port for an image skill. Each period the condition
    is encoded (``hold="live"``) or only the first one is (``hold="first"``: the paper's
    "conditioned on the initial image"), and the velocity (D) is held (zero-order hold).
    ``task_probabilities`` (K, or 0 for a vector condition) are the encoder's class
    probabilities and ``equilibrium`` (D) is x*(ϖ), the target the field goes to.
    """

    def __init__(self, skill: ConditionalSkill, rate: float = 30.0, hold: str = "live"):
        super().__init__()
        if not isinstance(skill, ConditionalSkill):
            raise NCDSError(f"ConditionalSkillSystem needs a ConditionalSkill, got {type(skill).__name__}; "
                            "use VelocityFieldSystem for an unconditional skill")
        if not (np.isfinite(rate) and rate > 0):
            raise NCDSError(f"field rate must be a positive number of Hz, got {rate}")
        if hold not in HOLDS:
            raise NCDSError(f"hold must be one of {HOLDS}, got {hold!r}")
        self.skill, self.rate, self.hold = skill, float(rate), hold
        cc = skill.condition_config
        D = skill.dim
        self._kind = cc.kind
        self._state = self.DeclareVectorInputPort("state", D)
        if cc.kind == "image":
            H, W, _ = cc.image_shape
            self._condition = self.DeclareAbstractInputPort("condition", AbstractValue.Make(ImageRgba8U(W, H)))
        else:
            self._condition = self.DeclareVectorInputPort("condition", cc.size if cc.kind == "vector" else 1)
        K = 0 if cc.kind == "vector" else cc.size
        self._velocity = self.DeclareDiscreteState(D)
        self._probabilities = self.DeclareDiscreteState(max(K, 1))
        self._equilibrium = self.DeclareDiscreteState(D)
        self._cached = None           # (raw condition key, encoded, x*)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / self.rate, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclareStateOutputPort("velocity", self._velocity)
        self.DeclareStateOutputPort("task_probabilities", self._probabilities)
        self.DeclareStateOutputPort("equilibrium", self._equilibrium)

    def _raw_condition(self, context):
        if not self._condition.HasValue(context):
            raise NCDSError("the condition port is not connected: a conditional skill needs its condition")
        if self._kind == "image":
            return rgb_of(self._condition.Eval(context))
        value = self._condition.Eval(context)
        return value if self._kind == "vector" else value[0]

    def _encoded(self, context):
        if self.hold == "first" and self._cached is not None and context.get_time() > 0:
            return self._cached[1:]
        raw = self._raw_condition(context)
        key = None if self._kind == "image" else np.asarray(raw, dtype=np.float64).tobytes()
        if key is None or self._cached is None or self._cached[0] != key:
            self._cached = (key, *self.skill.encode(raw))
        return self._cached[1:]

    def _update(self, context, discrete_state):
        try:
            encoded, x_star = self._encoded(context)
            x = self._state.Eval(context)
            v = self.skill.velocity_at(x, encoded, x_star)
            if not np.all(np.isfinite(v)):
                raise NCDSError("the velocity is not finite")
        except NCDSError as exc:
            raise RuntimeError(f"ConditionalSkillSystem at t={context.get_time():.3f} s: {exc}") from None
        sk = self.skill
        target = sk.scaling.from_model((sk.model.field.target if x_star is None else x_star[0]).double().numpy())
        p = encoded.weights()
        discrete_state.get_mutable_vector(self._velocity).SetFromVector(v)
        discrete_state.get_mutable_vector(self._equilibrium).SetFromVector(target)
        if p is not None:
            discrete_state.get_mutable_vector(self._probabilities).SetFromVector(p[0].double().numpy())
