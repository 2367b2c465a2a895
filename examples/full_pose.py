"""Follow a full-pose skill with the Panda: a latent NCDS on R³×SO(3) (the paper's synthetic
Angle/Sine pose set), its decoded velocity [ṗ; ṙ] turned into a spatial velocity
[J_l(r) ṙ; ṗ] that the Cartesian impedance controller tracks in position and orientation."""

from _common import SKILLS, main

if __name__ == "__main__":
    main("full_pose", __doc__, SKILLS / "pose.skill")
