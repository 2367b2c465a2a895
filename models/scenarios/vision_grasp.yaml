# The Panda reads a camera image of a soft toy at one of three table positions, goes to
# grasp it where it lies, then to the drop pose (paper Sec. vision-based grasp-and-drop).
# The skill never sees the toy's position, only the image (64×64, RenderEngineVtk).
name: vision_grasp
duration: 10.0
field_rate: 100.0
space: !Pose
  centre: [0.45, 0.0, 0.35]
vision:
  position: 2
  seed: 0
  hold: first          # condition on the first image (the paper's), or on every frame: live
  drop_skill: models/skills/vision_drop.skill
