"""A conditional skill as a Drake system: measured state and a condition port → velocity.

The condition port carries the raw task variable: a vector (R entries), a task label
(1 entry, an integer value) or, for an image-conditioned skill, the camera's RGBA image
(``ImageRgba8U``, e.g. an ``RgbdSensor``'s ``color_image``), encoded by the skill's frozen
backbone and trained head (paper Fig. architecture, block C).
"""

import numpy as np
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.sensors import ImageRgba8U

from ncds_drake.errors import NCDSError
from ncds_drake.fields.conditions import Encoded
from ncds_drake.systems.skill_base import SkillSystem

HOLDS = ("live", "first")


def rgb_of(image: ImageRgba8U) -> np.ndarray:
    """The (H, W, 3) uint8 RGB array of a Drake RGBA image."""
    return np.ascontiguousarray(np.asarray(image.data)[..., :3])


class ConditionalSkillSystem(SkillSystem):
    """ẋ = f(x; ϖ) of a conditional (or conditional latent) skill, every 1/rate seconds.

    .. pydrake_system::

        name: ConditionalSkillSystem
        input_ports:
        - state
        - condition
        output_ports:
        - velocity
        - update_seconds
        - fault
        - task_probabilities
        - equilibrium

    ``state`` (D) is the measured skill state; ``condition`` is a vector port (R, or 1 for a
    label) or an abstract ``ImageRgba8U`` port for an image skill. Each period the condition
    is encoded (``hold="live"``), or only at t = 0 (``hold="first"``: the paper's
    "conditioned on the initial image"); the encoding (embedding ϖ and x*) is discrete state,
    so the held condition lives in the Context. ``task_probabilities`` (K, or 1 for a vector
    condition) are the encoder's class probabilities and ``equilibrium`` (D) is x*(ϖ), the
    target the field goes to.
    """

    def __init__(self, skill, rate: float = 30.0, hold: str = "first", on_fault: str = "raise"):
        if skill.kind not in ("conditional", "conditional-latent"):
            raise NCDSError(f"ConditionalSkillSystem needs a task-conditional skill, got a {skill.kind} skill; "
                            "use skill_system(skill) for any kind")
        if hold not in HOLDS:
            raise NCDSError(f"hold must be one of {HOLDS}, got {hold!r}")
        super().__init__(skill, rate, on_fault)
        self.hold = hold
        cc = skill.condition_config
        self._kind = cc.kind
        if cc.kind == "image":
            H, W, _ = cc.image_shape
            self._condition = self.DeclareAbstractInputPort("condition", AbstractValue.Make(ImageRgba8U(W, H)))
        else:
            self._condition = self.DeclareVectorInputPort("condition", cc.size if cc.kind == "vector" else 1)
        K = 0 if cc.kind == "vector" else cc.size
        self._common = skill.equilibrium_rule == "common"
        self._embedding = self.DeclareDiscreteState(cc.out_dim)
        self._x_star = self.DeclareDiscreteState(skill.dim)       # model units (unused for a common target)
        self._probabilities = self.DeclareDiscreteState(max(K, 1))
        self._equilibrium = self.DeclareDiscreteState(skill.dim)
        self.declare_updates()
        self.DeclareStateOutputPort("task_probabilities", self._probabilities)
        self.DeclareStateOutputPort("equilibrium", self._equilibrium)

    def _raw_condition(self, context):
        if not self._condition.HasValue(context):
            raise NCDSError("the condition port is not connected: a conditional skill needs its condition")
        if self._kind == "image":
            return rgb_of(self._condition.Eval(context))
        value = self._condition.Eval(context)
        return value if self._kind == "vector" else value[0]

    def query(self, context, x: torch.Tensor) -> dict:
        sk = self.skill
        if self.hold == "live" or context.get_time() == 0.0:
            encoded, x_star = sk.encode_condition(self._raw_condition(context))
            p = encoded.weights()
            out = {self._embedding: encoded.embedding[0].double().numpy(),
                   self._equilibrium: sk.equilibrium_of(x_star)}
            if x_star is not None:
                out[self._x_star] = x_star[0].double().numpy()
            if p is not None:
                out[self._probabilities] = p[0].double().numpy()
        else:
            held = np.array(context.get_discrete_state(self._embedding).value())
            encoded = Encoded(torch.from_numpy(held).to(sk.dtype)[None])
            x_star = None if self._common else \
                torch.from_numpy(np.array(context.get_discrete_state(self._x_star).value())).to(sk.dtype)[None]
            out = {}
        out[self._velocity] = sk.velocity_at(x[0].double().numpy(), encoded, x_star)
        return out
