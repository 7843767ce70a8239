# Positions from the retracted end stop; the step is centred in the stroke (docs/design.md, decisions).
name: rm59104-step-15mm
description: 15 mm step with a 1 s cycloidal rise on rm59104 (Table 5.3.2, trajectory 1)
kind: step
start: 2.5 mm
height: 15 mm
rise_time: 1 s
duration: 3 s
