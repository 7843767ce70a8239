# Positions from the retracted end stop; the step is centred in the stroke (docs/design.md, decisions).
name: sm-6-ramp-1mms
description: ramp at 1 mm/s on sm-6 (Table 5.3.2, trajectory 2)
kind: ramp
start: 0.763 mm
speed: 1 mm/s
duration: 4 s
