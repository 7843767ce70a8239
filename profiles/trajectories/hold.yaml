# One position held (the identification experiments, whose controllers ignore the reference).
name: hold
description: hold one position
kind: hold
position: 2.7 mm
duration: 2 s
