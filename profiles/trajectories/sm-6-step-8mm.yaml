# Positions from the retracted end stop; the step is centred in the stroke (docs/design.md, decisions).
name: sm-6-step-8mm
description: 8 mm step with a 1 s cycloidal rise on sm-6 (Table 5.3.2, trajectory 1)
kind: step
start: 0.763 mm
height: 8 mm
rise_time: 1 s
duration: 3 s
