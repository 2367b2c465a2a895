# The TCP follows a 6-D pose skill x = [p − c_W; Log(R R_homeᵀ)], position and orientation,
# from the first demonstration's start. A latent skill's query is held for 1/100 s: at 25 Hz
# the bundled pose skill's steep chart turned the hold into a rotation chatter from start demo 3
# (docs/benchmarks/latent_sim.md).
name: full_pose
duration: 10.0
latent_field_rate: 100.0
start_demo: 0
space: !Pose
  centre: [0.45, 0.0, 0.35]
