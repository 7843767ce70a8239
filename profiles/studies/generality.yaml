# Thesis 5.3: the same two controller designs on two other miniature cylinders (Table 5.3.1),
# each with its own trajectories (Table 5.3.2) and tuned gains (Table 5.3.3, the 'experiment'
# set of each profile), against the 3SD-T of chapter 4 (Table 4.3.1). Five repetitions on a
# simulated rig. The normalised table (5.3.6) leaves trajectory 4 out, as the thesis does.
# In the model the RM59104 limit-cycles with the thesis's gains (its real rig did not), so it also
# runs with the profile's 'tuned' set (found by pneumo tune gains on the model).
name: generality
description: "5.3 · 3SD-T, SM-6 and RM59104 (thesis gains, and tuned), each with its own trajectories (Tables 5.3.4-5.3.6)"
controllers: [inverse-dynamics, backstepping]
gain_sets: [experiment]
sensors: [full]
repetitions: 5
seed: 0
nominal: 3sd-t
average_trajectories: [1, 2, 3]
scenarios:
  - name: 3sd-t
    profile: 3sd-t
    trajectories: [step-20mm, ramp-5mms, sine-1hz, sine-2hz]
  - name: sm-6
    profile: sm-6
    trajectories: [sm-6-step-8mm, sm-6-ramp-1mms, sm-6-sine-1hz, sm-6-sine-2hz]
  - name: rm59104
    profile: rm59104
    trajectories: [rm59104-step-15mm, rm59104-ramp-3mms, rm59104-sine-1hz, rm59104-sine-2hz]
  - name: rm59104 tuned
    profile: rm59104
    gain_sets: [tuned]
    trajectories: [rm59104-step-15mm, rm59104-ramp-3mms, rm59104-sine-1hz, rm59104-sine-2hz]
thesis:
  source: Tables 4.5.2, 5.3.4, 5.3.5 (rig experiments, mean ± sd of five tests)
  rmse_mm:
    3sd-t: {inverse-dynamics: [0.0611, 0.0716, 0.1241, 0.2283], backstepping: [0.0737, 0.0971, 0.1359, 0.2510]}
    sm-6: {inverse-dynamics: [0.0449, 0.0822, 0.1411, unstable], backstepping: [0.0554, 0.0678, 0.1090, 0.2755]}
    rm59104: {inverse-dynamics: [0.1236, 0.0561, 0.5662, 0.5707], backstepping: [0.1155, 0.0974, 0.4505, 0.4974]}
    rm59104 tuned: {inverse-dynamics: [0.1236, 0.0561, 0.5662, 0.5707], backstepping: [0.1155, 0.0974, 0.4505, 0.4974]}
  sd_mm:
    3sd-t: {inverse-dynamics: [0.0138, 0.0085, 0.0118, 0.0195], backstepping: [0.0258, 0.0238, 0.0171, 0.0108]}
    sm-6: {inverse-dynamics: [0.0023, 0.0209, 0.0061, null], backstepping: [0.0053, 0.0164, 0.0085, 0.0092]}
    rm59104: {inverse-dynamics: [0.0144, 0.0031, 0.0391, 0.0241], backstepping: [0.0053, 0.0099, 0.0252, 0.0402]}
    rm59104 tuned: {inverse-dynamics: [0.0144, 0.0031, 0.0391, 0.0241], backstepping: [0.0053, 0.0099, 0.0252, 0.0402]}
