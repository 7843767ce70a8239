# Table 4.3.1 trajectory 4.
name: sine-2hz
description: 2 Hz sine, 2.5 mm amplitude (Table 4.3.1, trajectory 4)
kind: sine
centre: 12.7 mm
amplitude: 2.5 mm
frequency: 2 Hz
duration: 5 s
