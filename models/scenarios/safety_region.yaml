# A latent pose skill inside its Riemannian safety region (paper Fig.
# real_robot_riemannian_modulation): a 4 cm sphere halfway along demonstration 0. The
# data guard keeps the hand on the demonstrations' region, the obstacle guard out of the
# sphere. Move the sphere with a schedule, e.g. `schedule: [[4.0, 0.5, 0.1, 0.3]]`.
name: safety_region
duration: 10.0
latent_field_rate: 100.0
start_demo: 0
space: !Pose
  centre: [0.45, 0.0, 0.35]
  obstacles:
    - on_demo: 0.5
      radius: 0.04
      weight: 10.0
