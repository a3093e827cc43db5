"""The tolerance file that tests and benchmarks give ``hexcal accuracy``: machining-class defaults
in mm and deg (the schema of docs/accuracy.md), and per-parameter overrides for the tests of the
``[parameters]`` table."""

MACHINING = """[units]
length = "mm"
angle = "deg"
[defaults]
joints = 0.05
offsets = 0.02
frame_position = 0.1
frame_angle = 0.01
"""

#: A sigma for one name and uniform bounds for a pattern, to append to :data:`MACHINING`.
OVERRIDES = """[parameters]
"base3.z" = 0.2
"leg*.offset" = { bounds = 0.05 }
"""
