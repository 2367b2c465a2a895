"""Draw a LASA shape on the table with the Panda: the skill's field, evaluated at the
measured tool-centre point every 5 ms, drives a Cartesian impedance controller."""

from _common import main

if __name__ == "__main__":
    main("draw_lasa", __doc__)
