"""Draw a V on the table from joint space: a 7-D latent NCDS skill, learned from the Panda's
IK-made V demonstrations, drives the joint velocities through an inverse-dynamics controller."""

from _common import SKILLS, main

if __name__ == "__main__":
    main("joint_space", __doc__, SKILLS / "panda_v.skill")
