# Thesis 5.4: the limit the valves' flow puts on the gains. The re-tuned gains of Table 5.4.1 on
# a 7.5 mm sine at 1, 2, 3 and 4 Hz, once with ideal valves (the desired chamber flow delivered
# without limit) and once with the identified (bipolynomial) valve models (Table 5.4.2). The
# thesis simulated with exact measurements; sensors observer (exact y and P, the observer's v, a).
name: valve-limits
description: "5.4 · re-tuned gains, 7.5 mm sine at 1-4 Hz, ideal vs real valves (Table 5.4.2)"
run_folders: all  # a row's folder repeats its run (log.csv, log.mat, profile.yaml), for the overlay figures
profile: 3sd-t
controllers: [inverse-dynamics, backstepping]
gain_sets: [retuned]
sensors: [observer]
repetitions: 1
nominal: ideal valves
trajectories:
  - {profile: sine-1hz, label: 1 Hz, set: {frequency: 1 Hz}}
  - {profile: sine-1hz, label: 2 Hz, set: {frequency: 2 Hz}}
  - {profile: sine-1hz, label: 3 Hz, set: {frequency: 3 Hz}}
  - {profile: sine-1hz, label: 4 Hz, set: {frequency: 4 Hz}}
scenarios:
  - name: ideal valves
    valve_model: ideal
  - name: real valves
    valve_model: bipolynomial
thesis:
  source: Table 5.4.2 (simulations)
  rmse_mm:
    ideal valves: {inverse-dynamics: [0.0230, 0.0809, 0.1715, 0.2846], backstepping: [0.0203, 0.0737, 0.1573, 0.2643]}
    real valves: {inverse-dynamics: [0.0252, 13.5043, 14.2260, 17.4753], backstepping: [15.6954, 16.0479, 16.8710, 22.4924]}
