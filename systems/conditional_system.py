"""A conditional skill as a Drake system: measured state and a condition port → velocity.

The condition port carries the raw task variable: a vector (R entries), a task label
(1 entry, an integer value) or, for an image-conditioned skill, the camera's RGBA image
(``ImageRgba8U``, e.g. an ``RgbdSensor``'s ``color_image``), encoded by the skill's frozen
backbone and trained head (paper Fig. architecture, block C).
"""

import math

import numpy as np
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.sensors import ImageRgba8U

from ncds_drake.errors import NCDSError
from ncds_drake.fields.conditions import Encoded
from ncds_drake.systems.skill_base import SkillSystem, checked_rate

HOLDS = ("live", "first")
FRAME_SLACK = 1e-9   # a frame time k/rate that floating point puts a hair early still counts as frame k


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
    label) or an abstract ``ImageRgba8U`` port for an image skill. The condition is encoded at
    t = 0 only (``hold="first"``: the paper's "conditioned on the initial image") or, with
    ``hold="live"``, again at every update, or, given ``condition_rate`` (a camera's frame
    rate), at the first update of each new frame k/condition_rate, so the field can run
    faster than the camera and a lazily rendering camera renders once a frame. The encoding
    (embedding ϖ and x*) and the frame index are discrete state, so the held condition lives
    in the Context. ``task_probabilities`` (K, or 1 for a vector
    condition) are the encoder's class probabilities and ``equilibrium`` (D) is x*(ϖ), the
    target the field goes to.
    """

    numpy_state = True      # velocity_at takes the measured state as an array

    def __init__(self, skill, rate: float | None = None, hold: str = "first", on_fault: str = "raise",
                 condition_rate: float | None = None):
        if skill.kind not in ("conditional", "conditional-latent"):
            raise NCDSError(f"ConditionalSkillSystem needs a task-conditional skill, got a {skill.kind} skill; "
                            "use skill_system(skill) for any kind")
        if hold not in HOLDS:
            raise NCDSError(f"hold must be one of {HOLDS}, got {hold!r}")
        super().__init__(skill, rate, on_fault)
        self.hold = hold
        self.condition_rate = None if condition_rate is None else checked_rate(condition_rate, "condition_rate")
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
        self._frame = self.DeclareDiscreteState(1)                # the condition frame last encoded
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

    def _new_frame(self, context) -> int | None:
        """The index of the condition frame to encode now, or None to keep the held one."""
        t = context.get_time()
        if t == 0.0:
            return 0
        if self.hold == "first":
            return None
        if self.condition_rate is None:
            return int(context.get_discrete_state(self._frame).GetAtIndex(0)) + 1
        frame = math.floor(t * self.condition_rate + FRAME_SLACK)
        return frame if frame > context.get_discrete_state(self._frame).GetAtIndex(0) else None

    def query(self, context, x: np.ndarray) -> dict:
        sk = self.skill
        frame = self._new_frame(context)
        if frame is not None:
            encoded, x_star = sk.encode_condition(self._raw_condition(context))
            p = encoded.weights()
            out = {self._embedding: encoded.embedding[0].double().numpy(),
                   self._equilibrium: sk.equilibrium_of(x_star), self._frame: np.array([float(frame)])}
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
        out[self._velocity] = sk.velocity_at(x[0], encoded, x_star)
        return out
