name: trapezoid
description: 15 mm move with a trapezoidal velocity profile
kind: trapezoid
start: 5 mm
distance: 15 mm
speed: 30 mm/s
duration: 2 s
