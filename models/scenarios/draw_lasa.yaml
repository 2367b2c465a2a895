# Draw a planar skill's shape on the table, starting at the first demonstration's start.
name: draw_lasa
duration: 10.0
start_demo: 0
space: !Planar
  width: 0.15          # the demos' bounding box becomes this wide on the table [m]
  centre: [0.45, 0.0]  # its centre, world xy [m]
  height: 0.03         # the TCP's height above the table [m]
