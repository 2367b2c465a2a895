# A 20 N push on the hand for 0.2 s in the middle of the drawing; the field, evaluated at
# the measured state, brings the hand back to the demonstrated path and the target.
name: push_recovery
duration: 10.0
start_demo: 0
space: !Planar {}
push:
  force: [0.0, 20.0, 0.0]
  start: 1.0
  duration: 0.2
