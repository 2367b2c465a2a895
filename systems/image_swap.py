"""A camera image replaced mid-run: a condition that changes during a simulation."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U


class ImageSwap(LeafSystem):
    """The camera image until ``time``, then a fixed ``image`` (a photo of the object moved):
    a condition changed mid-run (the paper's stated limitation), for a skill that reads
    every frame (``hold="live"``).

    .. pydrake_system::

        name: ImageSwap
        input_ports:
        - camera_image
        output_ports:
        - image
    """

    def __init__(self, time: float, image: np.ndarray):
        super().__init__()
        H, W, _ = image.shape
        self.time = float(time)
        self._swapped = ImageRgba8U(W, H)
        self._swapped.mutable_data[:, :, :3] = image
        self._swapped.mutable_data[:, :, 3] = 255
        self._in = self.DeclareAbstractInputPort("camera_image", AbstractValue.Make(ImageRgba8U(W, H)))
        self.DeclareAbstractOutputPort("image", lambda: AbstractValue.Make(ImageRgba8U(W, H)), self._calc)

    def _calc(self, context, output):
        output.set_value(self._swapped if context.get_time() >= self.time else self._in.Eval(context))
