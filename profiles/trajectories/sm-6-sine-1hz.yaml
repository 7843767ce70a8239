# Positions from the retracted end stop; the step is centred in the stroke (docs/design.md, decisions).
name: sm-6-sine-1hz
description: 1 Hz sine, 3 mm amplitude on sm-6 (Table 5.3.2, trajectory 3)
kind: sine
centre: 4.763 mm
amplitude: 3 mm
frequency: 1 Hz
duration: 5 s
