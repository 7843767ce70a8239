# The thesis's rig experiments (sections 4.5, 5.2 and 5.3), transcribed from its tables: every test as
# printed, the mean and the standard deviation as printed (nothing here is computed; the tests check
# that the tests give the printed means and deviations). `pneumo report thesis --table 4.5.1 --table
# 4.5.2 --table 5.2 --table 5.3` and the studies read this file; docs/thesis-tables.md describes it.
#
# A cell: the table it comes from, the system, the scenario (below), the controller, the trajectory's
# position (1-4: Table 4.3.1 for the 3SD-T, Table 5.3.2 for the others), the five tests, mean, sd
# (the sample standard deviation), and status: ok, or unstable (the rig lost the motion; no numbers).
# Every experiment ran with the `experiment` gains of its system (4.3.3, 4.4.3; Table 5.3.3).
gains: experiment

trajectories:
  3sd-t: [step-20mm, ramp-5mms, sine-1hz, sine-2hz]                                  # Table 4.3.1
  sm-6: [sm-6-step-8mm, sm-6-ramp-1mms, sm-6-sine-1hz, sm-6-sine-2hz]                 # Table 5.3.2, system 1
  rm59104: [rm59104-step-15mm, rm59104-ramp-3mms, rm59104-sine-1hz, rm59104-sine-2hz]  # Table 5.3.2, system 2

# What each scenario changes: `plant` in the simulated plant only (the controller keeps the nominal
# model: 5.2.1 tuned at M = 1.532 kg and kept the gains), `set` for plant and controller both
# (5.2.2: the controller compensates F_l = M*g).
scenarios:
  nominal: {}
  payload 2.326 kg: {plant: {load.moving_mass: 2.326 kg}}
  payload 1.106 kg: {plant: {load.moving_mass: 1.106 kg}}
  vertical: {set: {load.orientation: vertical}}

rmse_mm:
  # Table 4.5.2: the nonlinear controllers on the 3SD-T, nominal payload, horizontal.
  - {table: 4.5.2, system: 3sd-t, scenario: nominal, controller: inverse-dynamics, trajectory: 1, tests: [0.0772, 0.0400, 0.0568, 0.0646, 0.0667], mean: 0.0611, sd: 0.0138}
  - {table: 4.5.2, system: 3sd-t, scenario: nominal, controller: inverse-dynamics, trajectory: 2, tests: [0.0619, 0.0709, 0.0685, 0.0852, 0.0716], mean: 0.0716, sd: 0.0085}
  - {table: 4.5.2, system: 3sd-t, scenario: nominal, controller: inverse-dynamics, trajectory: 3, tests: [0.1086, 0.1157, 0.1260, 0.1357, 0.1343], mean: 0.1241, sd: 0.0118}
  - {table: 4.5.2, system: 3sd-t, scenario: nominal, controller: inverse-dynamics, trajectory: 4, tests: [0.2557, 0.2423, 0.2164, 0.2149, 0.2122], mean: 0.2283, sd: 0.0195}
  - {table: 4.5.2, system: 3sd-t, scenario: nominal, controller: backstepping, trajectory: 1, tests: [0.0515, 0.1184, 0.0652, 0.0646, 0.0688], mean: 0.0737, sd: 0.0258}
  - {table: 4.5.2, system: 3sd-t, scenario: nominal, controller: backstepping, trajectory: 2, tests: [0.0805, 0.0847, 0.1145, 0.1300, 0.0759], mean: 0.0971, sd: 0.0238}
  - {table: 4.5.2, system: 3sd-t, scenario: nominal, controller: backstepping, trajectory: 3, tests: [0.1134, 0.1268, 0.1427, 0.1589, 0.1377], mean: 0.1359, sd: 0.0171}
  - {table: 4.5.2, system: 3sd-t, scenario: nominal, controller: backstepping, trajectory: 4, tests: [0.2598, 0.2399, 0.2553, 0.2389, 0.2612], mean: 0.2510, sd: 0.0108}
  # Table 4.5.3: the PVA+FF+DZC controller (means only; its other columns are Table 4.5.2's means).
  - {table: 4.5.3, system: 3sd-t, scenario: nominal, controller: pva, trajectory: 1, mean: 0.3091}
  - {table: 4.5.3, system: 3sd-t, scenario: nominal, controller: pva, trajectory: 2, mean: 0.6744}
  - {table: 4.5.3, system: 3sd-t, scenario: nominal, controller: pva, trajectory: 3, mean: 0.9226}
  # Table 5.2.1: payload 2.326 kg in the plant, gains tuned at 1.532 kg.
  - {table: 5.2.1, system: 3sd-t, scenario: payload 2.326 kg, controller: inverse-dynamics, trajectory: 1, tests: [0.0756, 0.0536, 0.0430, 0.0768, 0.0484], mean: 0.0595, sd: 0.0157}
  - {table: 5.2.1, system: 3sd-t, scenario: payload 2.326 kg, controller: inverse-dynamics, trajectory: 3, tests: [0.2000, 0.1422, 0.1368, 0.1865, 0.1405], mean: 0.1612, sd: 0.0297}
  - {table: 5.2.1, system: 3sd-t, scenario: payload 2.326 kg, controller: backstepping, trajectory: 1, tests: [0.0798, 0.0847, 0.0825, 0.0402, 0.0406], mean: 0.0656, sd: 0.0231}
  - {table: 5.2.1, system: 3sd-t, scenario: payload 2.326 kg, controller: backstepping, trajectory: 3, tests: [0.1464, 0.1541, 0.1542, 0.1614, 0.1586], mean: 0.1549, sd: 0.0057}
  # Table 5.2.2: payload 1.106 kg, both controllers unstable (5.2.1: "only the experimental data for
  # the increased payload are documented").
  - {table: 5.2.2, system: 3sd-t, scenario: payload 1.106 kg, controller: inverse-dynamics, trajectory: 1, status: unstable}
  - {table: 5.2.2, system: 3sd-t, scenario: payload 1.106 kg, controller: inverse-dynamics, trajectory: 3, status: unstable}
  - {table: 5.2.2, system: 3sd-t, scenario: payload 1.106 kg, controller: backstepping, trajectory: 1, status: unstable}
  - {table: 5.2.2, system: 3sd-t, scenario: payload 1.106 kg, controller: backstepping, trajectory: 3, status: unstable}
  # Table 5.2.3: the cylinder vertical, nominal payload.
  - {table: 5.2.3, system: 3sd-t, scenario: vertical, controller: inverse-dynamics, trajectory: 1, tests: [0.1425, 0.1478, 0.1971, 0.1714, 0.1595], mean: 0.1636, sd: 0.0218}
  - {table: 5.2.3, system: 3sd-t, scenario: vertical, controller: inverse-dynamics, trajectory: 3, tests: [0.3472, 0.2256, 0.3882, 0.2477, 0.2767], mean: 0.2971, sd: 0.0685}
  - {table: 5.2.3, system: 3sd-t, scenario: vertical, controller: backstepping, trajectory: 1, tests: [0.0939, 0.0972, 0.0924, 0.0954, 0.1062], mean: 0.0970, sd: 0.0055}
  - {table: 5.2.3, system: 3sd-t, scenario: vertical, controller: backstepping, trajectory: 3, tests: [0.4926, 0.3940, 0.4768, 0.2144, 0.1957], mean: 0.3547, sd: 0.1418}
  # Table 5.3.4: system 1, the Clippard SM-6 pair, Table 5.3.3 gains.
  - {table: 5.3.4, system: sm-6, scenario: nominal, controller: inverse-dynamics, trajectory: 1, tests: [0.0472, 0.0422, 0.0428, 0.0467, 0.0456], mean: 0.0449, sd: 0.0023}
  - {table: 5.3.4, system: sm-6, scenario: nominal, controller: inverse-dynamics, trajectory: 2, tests: [0.0598, 0.0948, 0.0834, 0.1094, 0.0636], mean: 0.0822, sd: 0.0209}
  - {table: 5.3.4, system: sm-6, scenario: nominal, controller: inverse-dynamics, trajectory: 3, tests: [0.1356, 0.1490, 0.1349, 0.1453, 0.1405], mean: 0.1411, sd: 0.0061}
  - {table: 5.3.4, system: sm-6, scenario: nominal, controller: inverse-dynamics, trajectory: 4, status: unstable}
  - {table: 5.3.4, system: sm-6, scenario: nominal, controller: backstepping, trajectory: 1, tests: [0.0596, 0.0569, 0.0511, 0.0488, 0.0609], mean: 0.0554, sd: 0.0053}
  - {table: 5.3.4, system: sm-6, scenario: nominal, controller: backstepping, trajectory: 2, tests: [0.0963, 0.0555, 0.0625, 0.0588, 0.0659], mean: 0.0678, sd: 0.0164}
  - {table: 5.3.4, system: sm-6, scenario: nominal, controller: backstepping, trajectory: 3, tests: [0.0981, 0.1104, 0.1201, 0.1037, 0.1127], mean: 0.1090, sd: 0.0085}
  - {table: 5.3.4, system: sm-6, scenario: nominal, controller: backstepping, trajectory: 4, tests: [0.2600, 0.2844, 0.2758, 0.2784, 0.2792], mean: 0.2755, sd: 0.0092}
  # Table 5.3.5: system 2, the Norgren RM59104/C/20 pair, Table 5.3.3 gains.
  - {table: 5.3.5, system: rm59104, scenario: nominal, controller: inverse-dynamics, trajectory: 1, tests: [0.1232, 0.1400, 0.1350, 0.1042, 0.1159], mean: 0.1236, sd: 0.0144}
  - {table: 5.3.5, system: rm59104, scenario: nominal, controller: inverse-dynamics, trajectory: 2, tests: [0.0575, 0.0603, 0.0566, 0.0534, 0.0527], mean: 0.0561, sd: 0.0031}
  - {table: 5.3.5, system: rm59104, scenario: nominal, controller: inverse-dynamics, trajectory: 3, tests: [0.5491, 0.5115, 0.6156, 0.5692, 0.5857], mean: 0.5662, sd: 0.0391}
  - {table: 5.3.5, system: rm59104, scenario: nominal, controller: inverse-dynamics, trajectory: 4, tests: [0.5349, 0.5984, 0.5678, 0.5659, 0.5865], mean: 0.5707, sd: 0.0241}
  - {table: 5.3.5, system: rm59104, scenario: nominal, controller: backstepping, trajectory: 1, tests: [0.1152, 0.1183, 0.1101, 0.1230, 0.1111], mean: 0.1155, sd: 0.0053}
  - {table: 5.3.5, system: rm59104, scenario: nominal, controller: backstepping, trajectory: 2, tests: [0.1085, 0.1024, 0.1007, 0.0922, 0.0832], mean: 0.0974, sd: 0.0099}
  - {table: 5.3.5, system: rm59104, scenario: nominal, controller: backstepping, trajectory: 3, tests: [0.4210, 0.4541, 0.4558, 0.4344, 0.4874], mean: 0.4505, sd: 0.0252}
  - {table: 5.3.5, system: rm59104, scenario: nominal, controller: backstepping, trajectory: 4, tests: [0.4442, 0.4684, 0.5229, 0.5097, 0.5419], mean: 0.4974, sd: 0.0402}

# Table 4.5.1: the steady-state error of the step (trajectory 1), ± mm per test, and the range the
# thesis states (4.5: "a SSE of ±0.08 mm and ±0.05 mm").
sse_mm:
  - {table: 4.5.1, system: 3sd-t, scenario: nominal, controller: inverse-dynamics, trajectory: 1, tests: [0.06, 0.05, 0.06, 0.07, 0.08], range: 0.08}
  - {table: 4.5.1, system: 3sd-t, scenario: nominal, controller: backstepping, trajectory: 1, tests: [0.04, 0.04, 0.05, 0.04, 0.05], range: 0.05}

# The changes the text states: the average RMSE over trajectories 1 and 3 against nominal, in %
# (5.2.1: "increased by 19% on average ... only 5%"; 5.2.2: "increased by 149% ... 116%").
changes_pct:
  - {section: 5.2.1, scenario: payload 2.326 kg, controller: inverse-dynamics, trajectories: [1, 3], percent: 19}
  - {section: 5.2.1, scenario: payload 2.326 kg, controller: backstepping, trajectories: [1, 3], percent: 5}
  - {section: 5.2.2, scenario: vertical, controller: inverse-dynamics, trajectories: [1, 3], percent: 149}
  - {section: 5.2.2, scenario: vertical, controller: backstepping, trajectories: [1, 3], percent: 116}
