"""Valve mass-flow models (thesis 3.4): the fitted bipolynomial and sectional curves, the nozzle
formula, ISO 6358 and an ideal valve. Each is a ``pneumo.valve_models`` plugin."""
