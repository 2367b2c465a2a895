"""A cylinder stands on the demonstrated path: the modulated field (Huber et al.'s
G = E D E⁻¹) takes the hand around it to the target."""

from _common import main

if __name__ == "__main__":
    main("obstacle", __doc__)
