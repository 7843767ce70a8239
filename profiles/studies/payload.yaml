# Thesis 5.2.1: robustness to the moving payload. The controllers keep the nominal model
# (M = 1.532 kg, the 'experiment' gains of 4.3.3 / 4.4.3, tuned at nominal) while the simulated
# plant carries a heavier or lighter load: plant-only values (backend.sim.plant). Trajectories 1
# and 3 of Table 4.3.1, five repetitions with different sensor-noise seeds on a simulated rig
# (sensors full), as the thesis repeated each experiment five times (Tables 5.2.1-5.2.2).
name: payload
description: "5.2.1 · payload 1.106 / 1.532 / 2.326 kg in the plant only, gains tuned at nominal (Tables 5.2.1-5.2.2)"
profile: 3sd-t
controllers: [inverse-dynamics, backstepping]
gain_sets: [experiment]
trajectories: [step-20mm, sine-1hz]
sensors: [full]
repetitions: 5
seed: 0
nominal: 1.532 kg
scenarios:
  - name: 1.532 kg
  - name: 2.326 kg
    plant: {load.moving_mass: 2.326 kg}
  - name: 1.106 kg
    plant: {load.moving_mass: 1.106 kg}
thesis:
  source: Tables 4.5.2, 5.2.1, 5.2.2 (rig experiments, mean ± sd of five tests; the text of 5.2.1)
  rmse_mm:
    1.532 kg: {inverse-dynamics: [0.0611, 0.1241], backstepping: [0.0737, 0.1359]}
    2.326 kg: {inverse-dynamics: [0.0595, 0.1612], backstepping: [0.0656, 0.1549]}
    1.106 kg: {inverse-dynamics: [unstable, unstable], backstepping: [unstable, unstable]}
  sd_mm:
    1.532 kg: {inverse-dynamics: [0.0138, 0.0118], backstepping: [0.0258, 0.0171]}
    2.326 kg: {inverse-dynamics: [0.0157, 0.0297], backstepping: [0.0231, 0.0057]}
  change_pct:
    2.326 kg: {inverse-dynamics: 19, backstepping: 5}
