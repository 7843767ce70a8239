# bench-1: the rig of the example recordings (examples/recordings/generate.py), as a lab would
# first describe it: its geometry, load and supply measured, everything else still the 3sd-t's
# (the valves, the friction and the sensors' lines are what docs/guide/ identifies).
extends: 3sd-t
name: bench-1
cylinder:
  model: bench-1 cylinder
  bore: 12 mm
  rod: 4 mm
  stroke: 40 mm
  dead_volume_a: 3.1e-6 m^3
  dead_volume_b: 2.7e-6 m^3
load:
  moving_mass: 0.9 kg
gas:
  supply_pressure: 5 barg
loop:
  pressure_limit: 6 barg
