# Positions from the retracted end stop; the step is centred in the stroke (docs/design.md, decisions).
name: rm59104-sine-2hz
description: 2 Hz sine, 2.5 mm amplitude on rm59104 (Table 5.3.2, trajectory 4)
kind: sine
centre: 10.0 mm
amplitude: 2.5 mm
frequency: 2 Hz
duration: 5 s
