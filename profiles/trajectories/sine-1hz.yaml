# Table 4.3.1 trajectory 3. Centred at mid-stroke, starts at rest at its trough, rises by 2A along a
# cycloid over the first half period, then follows the cosine.
name: sine-1hz
description: 1 Hz sine, 7.5 mm amplitude (Table 4.3.1, trajectory 3)
kind: sine
centre: 12.7 mm
amplitude: 7.5 mm
frequency: 1 Hz
duration: 5 s
