# An example of a user's own profile: the 3SD-T rig mounted vertically with a heavier payload,
# run on an NI board. Copy it, change what differs on your rig, and check it with
#   pneumo profiles validate examples/profiles/my-rig.yaml
# then `pneumo run --profile examples/profiles/my-rig.yaml --ctrl backstepping`.
name: my-rig
description: 3SD-T rig, vertical, 2.326 kg payload, NI USB-6211
controller: backstepping
trajectory: step-20mm

cylinder:
  model: Clippard 3SD-T
  bore: 9.525 mm
  rod: 3.175 mm
  stroke: 25.4 mm
  dead_volume_a: 5.52e-6 m^3     # 3.3.9, chamber + tube
  dead_volume_b: 4.81e-6 m^3

load:
  moving_mass: 2.326 kg          # the heavier payload of 5.2.1
  orientation: vertical           # F_l = M*g, the rod lifting the load
  gravity: 9.81 m/s^2

gas:
  supply_pressure: 0.65 MPaa      # absolute (0.5487 MPa gauge)
  atmospheric_pressure: 101325 Pa
  temperature: 293.15 K           # not stated in the thesis (docs/design.md, decisions)
  gas_constant: 287 J/(kg*K)
  heat_capacity_ratio: 1.4

valves:
  model: bipolynomial             # used by the plant and by the controllers' back-solve
  # Common to all models: dead zone (3.4.1: no flow below 1.6 V) and the measured maximum flow of
  # Table 3.4.2. Each model's block follows; a block may override max_flow with the model's own.
  v1:                             # charges chamber A from the supply
    dead_zone: 1.6 V
    max_flow: 2.46e-4 kg/s
    bipolynomial:                 # 3.4.9; u in V, P in Pa, flow in kg/s
      coefficients: [-1.0191e-04, 5.5755e-10, -6.1582e-16, 5.8982e-05, -5.2252e-10, 6.5239e-16, 2.0092e-07, 1.0054e-10, -1.4980e-16]
      max_flow: 2.46e-4 kg/s
    sectional:                    # 3.4.5-3.4.8 (the thesis gives them for valve 1 only)
      final_pressure: [3.5714e5, -4.7143e5]                  # P_f(u) = c0*u + c1 [Pa]
      low_area: [-0.4779e-13, 3.0745e-13, -4.5428e-13, 1.3312e-13] # A11(u), cubic, highest power first
      high_area: [0.1645e-6, -0.4347e-6]                     # A12(u), linear, highest power first
      breakpoint: 3.0 V
      max_flow: 2.86e-4 kg/s
    nozzle:                       # 3.4.1 with A(u) = area_max * ((u - dz)/(5 V - dz))^exponent
      area_max: 1.603e-7 m^2      # choked flow at Ps equals the measured maximum flow
      exponent: 1.0
    iso6358:                      # ISO 6358 with C(u) = conductance_max * ((u - dz)/(5 V - dz))^exponent
      conductance_max: 3.19e-10 m^3/(s*Pa)   # C*rho0*Ps equals the measured maximum flow
      critical_ratio: 0.3
      exponent: 1.0
  v2:                             # exhausts chamber A to the atmosphere
    dead_zone: 1.6 V
    max_flow: 2.26e-4 kg/s
    bipolynomial:                 # Table A.1
      coefficients: [-4.4998e-05, 5.9260e-10, -1.0109e-15, 3.5487e-05, -4.7317e-10, 7.0595e-16, -5.6555e-06, 7.9544e-11, -8.5645e-17]
      max_flow: 2.56e-4 kg/s
    nozzle:
      area_max: 1.473e-7 m^2      # choked flow at P = Ps equals the measured maximum flow
      exponent: 1.0
    iso6358:
      conductance_max: 2.93e-10 m^3/(s*Pa)
      critical_ratio: 0.3
      exponent: 1.0
  v3:                             # charges chamber B from the supply
    dead_zone: 1.6 V
    max_flow: 2.99e-4 kg/s
    bipolynomial:
      coefficients: [-9.3344e-05, 9.7016e-10, -1.2429e-15, 6.9666e-05, -1.0056e-09, 1.3483e-15, 8.1698e-07, 1.9884e-10, -2.9833e-16]
      max_flow: 3.00e-4 kg/s
    nozzle:
      area_max: 1.949e-7 m^2
      exponent: 1.0
    iso6358:
      conductance_max: 3.88e-10 m^3/(s*Pa)
      critical_ratio: 0.3
      exponent: 1.0
  v4:                             # exhausts chamber B to the atmosphere
    dead_zone: 1.6 V
    max_flow: 1.53e-4 kg/s
    bipolynomial:
      coefficients: [-2.2503e-05, 4.0563e-10, -6.8382e-16, 1.5715e-05, -2.8343e-10, 4.0478e-16, -1.8110e-06, 3.8639e-11, -3.2427e-17]
      max_flow: 1.62e-4 kg/s
    nozzle:
      area_max: 9.97e-8 m^2
      exponent: 1.0
    iso6358:
      conductance_max: 1.99e-10 m^3/(s*Pa)
      critical_ratio: 0.3
      exponent: 1.0

friction:                         # 3.5.1, identified in 3.5
  model: stribeck
  coulomb: 3.15 N
  static: 5.66 N
  viscous: 5.68 N*s/m
  stribeck_velocity: 0.098 m/s
  stick_velocity: 1.0e-6 m/s
  lugre:                          # not identified in the thesis (6.3 recommends it); bristle values chosen
    bristle_stiffness: 1.0e5 N/m  # breakaway displacement Fs/sigma0 = 57 um
    bristle_damping: 300 N*s/m

sensors:
  mode: observer                  # ideal | observer | full
  pressure_a: {gain: -0.3352 MPa/V, offset: 0.7771 MPa}   # 3.2.1, gauge; P0 is added
  pressure_b: {gain: -0.3352 MPa/V, offset: 0.7738 MPa}
  position: {gain: -0.00575 m/V, offset: 0.0209 m}        # 3.2.2
  lowpass: {order: 4, cutoff: 200 Hz}                     # 3.2.3
  observer_gain: 200 1/s                                  # Kv of 4.2.3
  noise:                                                  # 3.2.3, after conditioning
    pressure: 1.5 kPa
    position: 0.02 mm
    pressure_frequency: 270 Hz
    position_frequency: 380 Hz
    adc_bits: 12
    adc_range: 10 V                                       # +-5 V
    seed: 0

loop:
  rate: 1000 Hz
  budget_fraction: 0.5            # compute must fit in half the period
  overrun: {policy: warn, max_consecutive: 10}
  safe_state: vent                # vent: charging closed, exhaust open; hold: all closed
  stroke_margin: 0.5 mm           # safe stop this close to an end stop
  pressure_limit: 0.7 MPaa        # safe stop above this chamber pressure (absolute)
  flush_interval: 0.1 s

backend:
  name: nidaqmx                   # `--backend sim` rehearses the same profile on the simulator
  nidaqmx:
    device: Dev1
    pressure_a: ai0
    pressure_b: ai1
    position: ai2
    v1: ao0
    v2: ao1
    v3: ao2
    v4: ao3
    input_range: 10 V
    terminal: rse
    timing: auto                  # hardware-timed single point where the board supports it
  sim:
    substep: 0.1 ms
    integrator: rk2                # Heun; 0.1 ms converged for Stribeck and LuGre (README)

controllers:
  open-loop:                      # section 3.6 validation signals
    settings: {amplitude: 5 V, frequency: 0.5 Hz, offset: 0 V}
  pva:                            # 4.2: PVA + FF + DZC, gains tuned on the rig
    gain_set: experiment
    gains:
      experiment: {kp: 350 V/m, kv: 15 V*s/m, ka: 0.5 V*s^2/m, kvff: 15 V*s/m, kaff: 1.1 V*s^2/m, dzc: 2.5 V}
  inverse-dynamics:               # 4.3
    gain_set: experiment
    gains:
      simulation: {lambda: 70 1/s, ks: 100 kg/s, lambda_a: 500 1/s, lambda_b: 500 1/s}   # 4.3.2
      experiment: {lambda: 60 1/s, ks: 70 kg/s, lambda_a: 350 1/s, lambda_b: 350 1/s}    # 4.3.3
      retuned: {lambda: 100 1/s, ks: 140 kg/s, lambda_a: 500 1/s, lambda_b: 500 1/s}     # Table 5.4.1
    settings:
      velocity_threshold: 1 mm/s  # v_th of 4.3.17 (docs/design.md, decisions)
      pressure_split: mid-range   # the second objective, 4.3.19
  backstepping:                   # 4.4
    gain_set: experiment
    gains:
      simulation: {k1: 60 1/s, k2: 70 1/s, k3: 500 1/s, k4: 500 1/s}    # 4.4.2
      experiment: {k1: 60 1/s, k2: 45 1/s, k3: 400 1/s, k4: 400 1/s}    # 4.4.3
      retuned: {k1: 100 1/s, k2: 140 1/s, k3: 500 1/s, k4: 500 1/s}     # Table 5.4.1
    settings:
      velocity_threshold: 1 mm/s
      pressure_split: mid-range
