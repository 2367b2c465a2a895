# The arm's seven joints follow a joint-space skill q̇ = f(q) (the Panda V drawings), by
# inverse dynamics; results at the joints and, through forward kinematics, at the TCP.
name: joint_space
duration: 10.0
latent_field_rate: 50.0
start_demo: 0
space: !Joint
  velocity_gain: 40.0
