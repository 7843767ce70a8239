# Thesis 5.2.2: the cylinder mounted vertically, rod up, nominal payload. Both the plant and the
# controllers know F_l = M*g (3.3.18; the controllers compensate it), so the orientation is set
# for both. Trajectories 1 and 3, five repetitions on a simulated rig (Tables 5.2.3-5.2.4).
name: orientation
description: "5.2.2 · horizontal vs vertical mounting (F_l = M·g) for plant and controller (Tables 5.2.3-5.2.4)"
profile: 3sd-t
controllers: [inverse-dynamics, backstepping]
gain_sets: [experiment]
trajectories: [step-20mm, sine-1hz]
sensors: [full]
repetitions: 5
seed: 0
nominal: horizontal
scenarios:
  - name: horizontal
    set: {load.orientation: horizontal}
  - name: vertical
    set: {load.orientation: vertical}
thesis:
  source: Tables 4.5.2, 5.2.3, 5.2.4 (rig experiments, mean ± sd of five tests; the text of 5.2.2)
  rmse_mm:
    horizontal: {inverse-dynamics: [0.0611, 0.1241], backstepping: [0.0737, 0.1359]}
    vertical: {inverse-dynamics: [0.1636, 0.2971], backstepping: [0.0970, 0.3547]}
  sd_mm:
    horizontal: {inverse-dynamics: [0.0138, 0.0118], backstepping: [0.0258, 0.0171]}
    vertical: {inverse-dynamics: [0.0218, 0.0685], backstepping: [0.0055, 0.1418]}
  change_pct:
    vertical: {inverse-dynamics: 149, backstepping: 116}
