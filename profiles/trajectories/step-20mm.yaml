# Table 4.3.1 trajectory 1: point to point, 0 to 20 mm with a cycloidal rise in the first second.
name: step-20mm
description: 20 mm step with a 1 s cycloidal rise, then a hold (Table 4.3.1, trajectory 1)
kind: step
start: 2.7 mm        # from the retracted end stop (docs/design.md, decisions)
height: 20 mm
rise_time: 1 s
duration: 3 s
