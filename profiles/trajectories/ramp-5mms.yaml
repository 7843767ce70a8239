# Table 4.3.1 trajectory 2.
name: ramp-5mms
description: ramp at 5 mm/s (Table 4.3.1, trajectory 2)
kind: ramp
start: 2.7 mm
speed: 5 mm/s
duration: 4 s
