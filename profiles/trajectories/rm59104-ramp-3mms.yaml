# Positions from the retracted end stop; the step is centred in the stroke (docs/design.md, decisions).
name: rm59104-ramp-3mms
description: ramp at 3 mm/s on rm59104 (Table 5.3.2, trajectory 2)
kind: ramp
start: 2.5 mm
speed: 3 mm/s
duration: 4 s
