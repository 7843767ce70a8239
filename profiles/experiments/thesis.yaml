# The thesis's closed-loop experiments on its three rigs, as experiment statistics for
# `pneumo identify twin` and `pneumo report thesis` (RMSE in mm of five repeats each, the thesis's
# mean and standard deviation as printed; "unstable" where the thesis reports the rig unstable).
# Tables 4.5.2 (3SD-T, nominal), 4.5.3 (PVA: means only), 5.2.1/5.2.2 (payload 2.326 kg and 1.106 kg,
# plant-only: the controllers keep the 1.532 kg model), 5.2.3 (vertical orientation, known to the
# controllers: they compensate F_l = M g), 5.3.4 (SM-6) and 5.3.5 (RM59104/C/20), all with the gains
# the thesis used on each rig (the profiles' `experiment` gain sets: 4.3.3, 4.4.3 and Table 5.3.3).
# Trajectories 1-4 are Table 4.3.1's (3SD-T) and Table 5.3.2's (SM-6, RM59104). After the cells:
# the trajectories' positions, Table 4.5.1's steady-state errors and the changes the text states.
# Nothing here is computed: the tests check that the repeats give the printed means and deviations.
name: thesis
description: closed-loop experiments of the thesis on the 3SD-T, SM-6 and RM59104 rigs
sensors: full
experiments:
  - id: 4.5.2/3sd-t/id/1
    table: "4.5.2"
    system: 3sd-t
    controller: inverse-dynamics
    trajectory: step-20mm
    scenario: nominal
    rmse_mm: [0.0772, 0.0400, 0.0568, 0.0646, 0.0667]
    rmse_mean_mm: 0.0611
    rmse_sd_mm: 0.0138
    status: ok
  - id: 4.5.2/3sd-t/id/2
    table: "4.5.2"
    system: 3sd-t
    controller: inverse-dynamics
    trajectory: ramp-5mms
    scenario: nominal
    rmse_mm: [0.0619, 0.0709, 0.0685, 0.0852, 0.0716]
    rmse_mean_mm: 0.0716
    rmse_sd_mm: 0.0085
    status: ok
  - id: 4.5.2/3sd-t/id/3
    table: "4.5.2"
    system: 3sd-t
    controller: inverse-dynamics
    trajectory: sine-1hz
    scenario: nominal
    rmse_mm: [0.1086, 0.1157, 0.1260, 0.1357, 0.1343]
    rmse_mean_mm: 0.1241
    rmse_sd_mm: 0.0118
    status: ok
  - id: 4.5.2/3sd-t/id/4
    table: "4.5.2"
    system: 3sd-t
    controller: inverse-dynamics
    trajectory: sine-2hz
    scenario: nominal
    rmse_mm: [0.2557, 0.2423, 0.2164, 0.2149, 0.2122]
    rmse_mean_mm: 0.2283
    rmse_sd_mm: 0.0195
    status: ok
  - id: 4.5.2/3sd-t/bs/1
    table: "4.5.2"
    system: 3sd-t
    controller: backstepping
    trajectory: step-20mm
    scenario: nominal
    rmse_mm: [0.0515, 0.1184, 0.0652, 0.0646, 0.0688]
    rmse_mean_mm: 0.0737
    rmse_sd_mm: 0.0258
    status: ok
  - id: 4.5.2/3sd-t/bs/2
    table: "4.5.2"
    system: 3sd-t
    controller: backstepping
    trajectory: ramp-5mms
    scenario: nominal
    rmse_mm: [0.0805, 0.0847, 0.1145, 0.1300, 0.0759]
    rmse_mean_mm: 0.0971
    rmse_sd_mm: 0.0238
    status: ok
  - id: 4.5.2/3sd-t/bs/3
    table: "4.5.2"
    system: 3sd-t
    controller: backstepping
    trajectory: sine-1hz
    scenario: nominal
    rmse_mm: [0.1134, 0.1268, 0.1427, 0.1589, 0.1377]
    rmse_mean_mm: 0.1359
    rmse_sd_mm: 0.0171
    status: ok
  - id: 4.5.2/3sd-t/bs/4
    table: "4.5.2"
    system: 3sd-t
    controller: backstepping
    trajectory: sine-2hz
    scenario: nominal
    rmse_mm: [0.2598, 0.2399, 0.2553, 0.2389, 0.2612]
    rmse_mean_mm: 0.2510
    rmse_sd_mm: 0.0108
    status: ok
  - id: 5.2.1/3sd-t/id/1/payload-2.326kg
    table: "5.2.1"
    system: 3sd-t
    controller: inverse-dynamics
    trajectory: step-20mm
    scenario: payload-2.326kg
    plant: {load.moving_mass: 2.326 kg}
    rmse_mm: [0.0756, 0.0536, 0.0430, 0.0768, 0.0484]
    rmse_mean_mm: 0.0595
    rmse_sd_mm: 0.0157
    status: ok
  - id: 5.2.1/3sd-t/id/3/payload-2.326kg
    table: "5.2.1"
    system: 3sd-t
    controller: inverse-dynamics
    trajectory: sine-1hz
    scenario: payload-2.326kg
    plant: {load.moving_mass: 2.326 kg}
    rmse_mm: [0.2000, 0.1422, 0.1368, 0.1865, 0.1405]
    rmse_mean_mm: 0.1612
    rmse_sd_mm: 0.0297
    status: ok
  - id: 5.2.1/3sd-t/bs/1/payload-2.326kg
    table: "5.2.1"
    system: 3sd-t
    controller: backstepping
    trajectory: step-20mm
    scenario: payload-2.326kg
    plant: {load.moving_mass: 2.326 kg}
    rmse_mm: [0.0798, 0.0847, 0.0825, 0.0402, 0.0406]
    rmse_mean_mm: 0.0656
    rmse_sd_mm: 0.0231
    status: ok
  - id: 5.2.1/3sd-t/bs/3/payload-2.326kg
    table: "5.2.1"
    system: 3sd-t
    controller: backstepping
    trajectory: sine-1hz
    scenario: payload-2.326kg
    plant: {load.moving_mass: 2.326 kg}
    rmse_mm: [0.1464, 0.1541, 0.1542, 0.1614, 0.1586]
    rmse_mean_mm: 0.1549
    rmse_sd_mm: 0.0057
    status: ok
  - id: 5.2.2/3sd-t/id/1/payload-1.106kg
    table: "5.2.2"
    system: 3sd-t
    controller: inverse-dynamics
    trajectory: step-20mm
    scenario: payload-1.106kg
    plant: {load.moving_mass: 1.106 kg}
    status: unstable   # Table 5.2.2: unstable
  - id: 5.2.2/3sd-t/id/3/payload-1.106kg
    table: "5.2.2"
    system: 3sd-t
    controller: inverse-dynamics
    trajectory: sine-1hz
    scenario: payload-1.106kg
    plant: {load.moving_mass: 1.106 kg}
    status: unstable   # Table 5.2.2: unstable
  - id: 5.2.2/3sd-t/bs/1/payload-1.106kg
    table: "5.2.2"
    system: 3sd-t
    controller: backstepping
    trajectory: step-20mm
    scenario: payload-1.106kg
    plant: {load.moving_mass: 1.106 kg}
    status: unstable   # Table 5.2.2: unstable
  - id: 5.2.2/3sd-t/bs/3/payload-1.106kg
    table: "5.2.2"
    system: 3sd-t
    controller: backstepping
    trajectory: sine-1hz
    scenario: payload-1.106kg
    plant: {load.moving_mass: 1.106 kg}
    status: unstable   # Table 5.2.2: unstable
  - id: 5.2.3/3sd-t/id/1/vertical
    table: "5.2.3"
    system: 3sd-t
    controller: inverse-dynamics
    trajectory: step-20mm
    scenario: vertical
    set: {load.orientation: vertical}
    rmse_mm: [0.1425, 0.1478, 0.1971, 0.1714, 0.1595]
    rmse_mean_mm: 0.1636
    rmse_sd_mm: 0.0218
    status: ok
  - id: 5.2.3/3sd-t/id/3/vertical
    table: "5.2.3"
    system: 3sd-t
    controller: inverse-dynamics
    trajectory: sine-1hz
    scenario: vertical
    set: {load.orientation: vertical}
    rmse_mm: [0.3472, 0.2256, 0.3882, 0.2477, 0.2767]
    rmse_mean_mm: 0.2971
    rmse_sd_mm: 0.0685
    status: ok
  - id: 5.2.3/3sd-t/bs/1/vertical
    table: "5.2.3"
    system: 3sd-t
    controller: backstepping
    trajectory: step-20mm
    scenario: vertical
    set: {load.orientation: vertical}
    rmse_mm: [0.0939, 0.0972, 0.0924, 0.0954, 0.1062]
    rmse_mean_mm: 0.0970
    rmse_sd_mm: 0.0055
    status: ok
  - id: 5.2.3/3sd-t/bs/3/vertical
    table: "5.2.3"
    system: 3sd-t
    controller: backstepping
    trajectory: sine-1hz
    scenario: vertical
    set: {load.orientation: vertical}
    rmse_mm: [0.4926, 0.3940, 0.4768, 0.2144, 0.1957]
    rmse_mean_mm: 0.3547
    rmse_sd_mm: 0.1418
    status: ok
  - id: 5.3.4/sm-6/id/1
    table: "5.3.4"
    system: sm-6
    controller: inverse-dynamics
    trajectory: sm-6-step-8mm
    scenario: nominal
    rmse_mm: [0.0472, 0.0422, 0.0428, 0.0467, 0.0456]
    rmse_mean_mm: 0.0449
    rmse_sd_mm: 0.0023
    status: ok
  - id: 5.3.4/sm-6/id/2
    table: "5.3.4"
    system: sm-6
    controller: inverse-dynamics
    trajectory: sm-6-ramp-1mms
    scenario: nominal
    rmse_mm: [0.0598, 0.0948, 0.0834, 0.1094, 0.0636]
    rmse_mean_mm: 0.0822
    rmse_sd_mm: 0.0209
    status: ok
  - id: 5.3.4/sm-6/id/3
    table: "5.3.4"
    system: sm-6
    controller: inverse-dynamics
    trajectory: sm-6-sine-1hz
    scenario: nominal
    rmse_mm: [0.1356, 0.1490, 0.1349, 0.1453, 0.1405]
    rmse_mean_mm: 0.1411
    rmse_sd_mm: 0.0061
    status: ok
  - id: 5.3.4/sm-6/id/4
    table: "5.3.4"
    system: sm-6
    controller: inverse-dynamics
    trajectory: sm-6-sine-2hz
    scenario: nominal
    status: unstable   # Table 5.3.4: unstable
  - id: 5.3.4/sm-6/bs/1
    table: "5.3.4"
    system: sm-6
    controller: backstepping
    trajectory: sm-6-step-8mm
    scenario: nominal
    rmse_mm: [0.0596, 0.0569, 0.0511, 0.0488, 0.0609]
    rmse_mean_mm: 0.0554
    rmse_sd_mm: 0.0053
    status: ok
  - id: 5.3.4/sm-6/bs/2
    table: "5.3.4"
    system: sm-6
    controller: backstepping
    trajectory: sm-6-ramp-1mms
    scenario: nominal
    rmse_mm: [0.0963, 0.0555, 0.0625, 0.0588, 0.0659]
    rmse_mean_mm: 0.0678
    rmse_sd_mm: 0.0164
    status: ok
  - id: 5.3.4/sm-6/bs/3
    table: "5.3.4"
    system: sm-6
    controller: backstepping
    trajectory: sm-6-sine-1hz
    scenario: nominal
    rmse_mm: [0.0981, 0.1104, 0.1201, 0.1037, 0.1127]
    rmse_mean_mm: 0.1090
    rmse_sd_mm: 0.0085
    status: ok
  - id: 5.3.4/sm-6/bs/4
    table: "5.3.4"
    system: sm-6
    controller: backstepping
    trajectory: sm-6-sine-2hz
    scenario: nominal
    rmse_mm: [0.2600, 0.2844, 0.2758, 0.2784, 0.2792]
    rmse_mean_mm: 0.2755
    rmse_sd_mm: 0.0092
    status: ok
  - id: 5.3.5/rm59104/id/1
    table: "5.3.5"
    system: rm59104
    controller: inverse-dynamics
    trajectory: rm59104-step-15mm
    scenario: nominal
    rmse_mm: [0.1232, 0.1400, 0.1350, 0.1042, 0.1159]
    rmse_mean_mm: 0.1236
    rmse_sd_mm: 0.0144
    status: ok
  - id: 5.3.5/rm59104/id/2
    table: "5.3.5"
    system: rm59104
    controller: inverse-dynamics
    trajectory: rm59104-ramp-3mms
    scenario: nominal
    rmse_mm: [0.0575, 0.0603, 0.0566, 0.0534, 0.0527]
    rmse_mean_mm: 0.0561
    rmse_sd_mm: 0.0031
    status: ok
  - id: 5.3.5/rm59104/id/3
    table: "5.3.5"
    system: rm59104
    controller: inverse-dynamics
    trajectory: rm59104-sine-1hz
    scenario: nominal
    rmse_mm: [0.5491, 0.5115, 0.6156, 0.5692, 0.5857]
    rmse_mean_mm: 0.5662
    rmse_sd_mm: 0.0391
    status: ok
  - id: 5.3.5/rm59104/id/4
    table: "5.3.5"
    system: rm59104
    controller: inverse-dynamics
    trajectory: rm59104-sine-2hz
    scenario: nominal
    rmse_mm: [0.5349, 0.5984, 0.5678, 0.5659, 0.5865]
    rmse_mean_mm: 0.5707
    rmse_sd_mm: 0.0241
    status: ok
  - id: 5.3.5/rm59104/bs/1
    table: "5.3.5"
    system: rm59104
    controller: backstepping
    trajectory: rm59104-step-15mm
    scenario: nominal
    rmse_mm: [0.1152, 0.1183, 0.1101, 0.1230, 0.1111]
    rmse_mean_mm: 0.1155
    rmse_sd_mm: 0.0053
    status: ok
  - id: 5.3.5/rm59104/bs/2
    table: "5.3.5"
    system: rm59104
    controller: backstepping
    trajectory: rm59104-ramp-3mms
    scenario: nominal
    rmse_mm: [0.1085, 0.1024, 0.1007, 0.0922, 0.0832]
    rmse_mean_mm: 0.0974
    rmse_sd_mm: 0.0099
    status: ok
  - id: 5.3.5/rm59104/bs/3
    table: "5.3.5"
    system: rm59104
    controller: backstepping
    trajectory: rm59104-sine-1hz
    scenario: nominal
    rmse_mm: [0.4210, 0.4541, 0.4558, 0.4344, 0.4874]
    rmse_mean_mm: 0.4505
    rmse_sd_mm: 0.0252
    status: ok
  - id: 5.3.5/rm59104/bs/4
    table: "5.3.5"
    system: rm59104
    controller: backstepping
    trajectory: rm59104-sine-2hz
    scenario: nominal
    rmse_mm: [0.4442, 0.4684, 0.5229, 0.5097, 0.5419]
    rmse_mean_mm: 0.4974
    rmse_sd_mm: 0.0402
    status: ok
  # Table 4.5.3: the PVA+FF+DZC controller on trajectories 1-3 (means only; the table's other two
  # columns are Table 4.5.2's means).
  - id: 4.5.3/3sd-t/pva/1
    table: "4.5.3"
    system: 3sd-t
    controller: pva
    trajectory: step-20mm
    scenario: nominal
    rmse_mean_mm: 0.3091
    status: ok
  - id: 4.5.3/3sd-t/pva/2
    table: "4.5.3"
    system: 3sd-t
    controller: pva
    trajectory: ramp-5mms
    scenario: nominal
    rmse_mean_mm: 0.6744
    status: ok
  - id: 4.5.3/3sd-t/pva/3
    table: "4.5.3"
    system: 3sd-t
    controller: pva
    trajectory: sine-1hz
    scenario: nominal
    rmse_mean_mm: 0.9226
    status: ok

# The trajectories' positions 1-4 (Table 4.3.1 for the 3SD-T, Table 5.3.2 for the others), as the
# thesis numbers them in its tables and text.
trajectories:
  3sd-t: [step-20mm, ramp-5mms, sine-1hz, sine-2hz]
  sm-6: [sm-6-step-8mm, sm-6-ramp-1mms, sm-6-sine-1hz, sm-6-sine-2hz]
  rm59104: [rm59104-step-15mm, rm59104-ramp-3mms, rm59104-sine-1hz, rm59104-sine-2hz]

# Table 4.5.1: the step's steady-state error, ± mm per test, and the range the thesis states
# (4.5: "a SSE of ±0.08 mm and ±0.05 mm").
steady_state:
  - {table: "4.5.1", system: 3sd-t, controller: inverse-dynamics, trajectory: step-20mm, sse_mm: [0.06, 0.05, 0.06, 0.07, 0.08], range_mm: 0.08}
  - {table: "4.5.1", system: 3sd-t, controller: backstepping, trajectory: step-20mm, sse_mm: [0.04, 0.04, 0.05, 0.04, 0.05], range_mm: 0.05}

# The changes the text states: the RMSE averaged over trajectories 1 and 3 against nominal, in %
# (5.2.1: "increased by 19% on average ... only 5%"; 5.2.2: "increased by 149% ... 116%").
stated_changes:
  - {section: 5.2.1, scenario: payload-2.326kg, controller: inverse-dynamics, trajectories: [1, 3], percent: 19}
  - {section: 5.2.1, scenario: payload-2.326kg, controller: backstepping, trajectories: [1, 3], percent: 5}
  - {section: 5.2.2, scenario: vertical, controller: inverse-dynamics, trajectories: [1, 3], percent: 149}
  - {section: 5.2.2, scenario: vertical, controller: backstepping, trajectories: [1, 3], percent: 116}
