# The rig-grade twin of the 3SD-T rig: the model profile (3sd-t, what the controllers know) plus
# plant-only effects of the real bench (docs/rig-twin.md). The valve time constant and the
# friction factor and spread were fitted on Table 4.5.2 alone (the nominal experiments); every
# other experimental table is a prediction. Refit with:
#   pneumo identify twin thesis --fit-on 4.5.2 --profile 3sd-t --write 3sd-t-rig.yaml
# (5 seeds a cell, 40 evaluations, cost 0.762; 2 min on a quiet 2-core machine)
extends: 3sd-t
name: 3sd-t-rig
description: rig-grade twin of the Clippard 3SD-T rig (valve lag, I/O latency, 12-bit DAC, friction spread; sensors full)
sensors:
  mode: full                      # noise, 12-bit ADC, low-pass and observer (3.2.3, 4.2.3)
backend:
  sim:
    rig:
      valve_dynamics: {order: 1, time_constant: 1.912 ms}  # fitted on Table 4.5.2: 1.912 ± 0.24 ms
      latency_ticks: 1            # the command acts from the next sample (the I/O, not fitted)
      dac: {bits: 12, range: 10 V}                     # the I/O board's 12-bit D/A, +-5 V
      friction: {scale: 0.9839, spread: 0.07337}       # fitted on Table 4.5.2: scale 0.98 ± 0.16, spread 0.073 ± 0.11
