# A cylinder standing on the demonstrated path; the modulated field goes around it.
# It is 4 cm tall, below the hand's body (which sits about 5 cm above the table when the
# tool centre point draws at 3 cm); the margin covers the finger pads around the TCP.
name: obstacle
duration: 12.0
start_demo: 0
space: !Planar
  obstacles:
    - radius: 0.015
      height: 0.04
      on_demo: 0.45
      margin: 0.025
