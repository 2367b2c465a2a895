"""Dataset generators that need Drake: the Panda V joint-space demonstrations (``panda_v``)
and the rendered vision grasp-and-drop set (``vision_set``). Run each with ``python -m``."""
