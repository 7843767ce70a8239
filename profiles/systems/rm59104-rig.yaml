# The rig-grade twin of the Norgren RM59104/C/20 pair rig (5.3): the model profile (rm59104) plus
# the rig block of 3sd-t-rig, fitted on Table 4.5.2 alone (the 3SD-T's nominal experiments): the same
# valves and I/O board (5.3: "the same proportional valves as described in chapter 3"), the
# friction as the same factor on this system's own parameters. Tables 5.3.4-5.3.5 are predictions.
extends: rm59104
name: rm59104-rig
description: rig-grade twin of the Norgren RM59104/C/20 pair rig (valve lag, I/O latency, 12-bit DAC, friction spread; sensors full)
sensors:
  mode: full                      # noise, 12-bit ADC, low-pass and observer (3.2.3, 4.2.3)
backend:
  sim:
    rig:
      valve_dynamics: {order: 1, time_constant: 1.912 ms}  # fitted on Table 4.5.2: 1.912 ± 0.24 ms
      latency_ticks: 1            # the command acts from the next sample (the I/O, not fitted)
      dac: {bits: 12, range: 10 V}                     # the I/O board's 12-bit D/A, +-5 V
      friction: {scale: 0.9839, spread: 0.07337}       # fitted on Table 4.5.2: scale 0.98 ± 0.16, spread 0.073 ± 0.11
