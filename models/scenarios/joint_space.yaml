# The arm's seven joints follow a joint-space skill q̇ = f(q) (the Panda V drawings), by
# inverse dynamics; results at the joints and, through forward kinematics, at the TCP.
name: joint_space
duration: 10.0
latent_field_rate: 100.0
start_demo: 0
space: !Joint
  # K_v = 150 /s (time constant 6.7 ms). The bundled panda_v skill's chart is steep near the
  # target (‖∂Φ⁻¹/∂q‖ in the hundreds per rad), so the few mrad of velocity lag that K_v = 40
  # leaves move the chart coordinates by whole units: from demo 6 the arm came within 0.02 rad
  # of the target, then the commanded velocity jumped and threw it back (a limit cycle).
  velocity_gain: 150.0
