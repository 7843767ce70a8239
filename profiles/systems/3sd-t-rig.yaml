# The rig-grade twin of the 3SD-T rig: the model profile (3sd-t, what the controllers know) plus
# plant-only effects of the real bench (docs/rig-twin.md). The valve time constant and the
# friction factor and spread were fitted on Table 4.5.2 alone (the nominal experiments); every
# other experimental table is a prediction. Refit with:
#   pneumo identify twin thesis --fit-on 4.5.2 --profile 3sd-t --seeds 3 --budget 24 \
#     --param valve_dynamics.time_constant=0.3ms:15ms:2.5ms --param friction.scale=0.7:1.5:1.05 \
#     --param friction.spread=0:0.3:0.06 --write 3sd-t-rig.yaml
extends: 3sd-t
name: 3sd-t-rig
description: rig-grade twin of the Clippard 3SD-T rig (valve lag, I/O latency, 12-bit DAC, friction spread; sensors full)
sensors:
  mode: full                      # noise, 12-bit ADC, low-pass and observer (3.2.3, 4.2.3)
backend:
  sim:
    rig:
      valve_dynamics: {order: 1, time_constant: 1.689 ms}  # fitted on Table 4.5.2: 1.689 ± 0.2 ms
      latency_ticks: 1            # the command acts from the next sample (the I/O, not fitted)
      dac: {bits: 12, range: 10 V}                     # the I/O board's 12-bit D/A, +-5 V
      friction: {scale: 0.9887, spread: 0.09353}       # fitted on Table 4.5.2: scale 0.99 ± 0.16, spread 0.094 ± 0.082
