# Positions from the retracted end stop; the step is centred in the stroke (docs/design.md, decisions).
name: rm59104-sine-1hz
description: 1 Hz sine, 7.5 mm amplitude on rm59104 (Table 5.3.2, trajectory 3)
kind: sine
centre: 10.0 mm
amplitude: 7.5 mm
frequency: 1 Hz
duration: 5 s
