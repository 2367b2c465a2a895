# Draw the skill's shape on the table, starting at the first demonstration's start.
name: draw_lasa
duration: 10.0
start_demo: 0
