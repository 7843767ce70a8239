"""Identification of the plant from recordings (thesis chapter 3): sensor calibration (3.2.2),
valve mass flow (3.4.1–3.4.2) with its bipolynomial surface (3.4.9), and friction (3.5).

Every function here works on plain numpy columns (a run folder's ``log.csv`` read back, or a
recording with units in its header: ``docs/identification.md``), is callable from a notebook, and
raises a one-line :class:`~pneumo_cli.errors.PneumoError` naming the file and what was expected on
bad input. The ``pneumo identify``, ``pneumo calibrate`` and ``pneumo validate`` commands are thin
layers on top. Modules: :mod:`.recordings` (input, the zero-phase filter), :mod:`.calibration`
(3.2.2), :mod:`.valves` (3.4), :mod:`.friction` (3.5), :mod:`.validate` (3.6), :mod:`.procedures`
(the experiments through the run loop), :mod:`.writing` (profile overlays).

Each experiment and identification takes one request (:class:`~.valves.ValveRequest`,
:class:`~.friction.FrictionRequest`, :class:`~.procedures.ValveExperiment`,
:class:`~.procedures.FrictionExperiment`): the inputs and every choice of the method, with the
defaults below. Decisions on what the thesis leaves open are fields of those requests, documented where they act:

* Signals. The thesis differentiates the *raw* measurements, filtered offline with a zero-phase
  Butterworth filter (``filtfilt``). A run folder records both the raw sensor volts (``y_V``,
  ``pa_V``, ``pb_V``) and the loop's estimate; ``signals="raw"`` (the default when the volts are
  there) converts the volts with the calibration of the run's own profile; ``"estimate"`` takes
  the loop's ``y``, ``pa``, ``pb``, ``"true"`` a simulator's true state.
* Filtering: :func:`~pneumo_cli.identify.recordings.zero_phase` (second-order sections, odd
  extension about fitted end values). Valves: 6th order (3.4.1), 25 Hz by default; friction: 4th
  order, 40 Hz (see :mod:`pneumo_cli.identify.valves` and :mod:`pneumo_cli.identify.friction`).
* Valve mesh, caps and the models compared: :func:`~pneumo_cli.identify.valves.identify_valve`.
* Friction samples, bins, start and degeneracy: the notes of :mod:`pneumo_cli.identify.friction`.
"""

from pneumo_cli.identify.calibration import (
    ADC_RAIL_V, FitStats, LinearFit, SensorCalibration, SensorFit, adc_rail_V, calibrate_linear, calibrate_sensors,
    read_calibration_table, read_sensor_points, write_calibration_table,
)
from pneumo_cli.identify.friction import (
    FrictionIdentification, FrictionMap, FrictionRequest, FrictionSamples, FrictionSampling, bin_friction, fit_stribeck, friction_samples,
    identify_friction, initial_guess, plot_friction, stribeck, velocity_bin_edges,
)
from pneumo_cli.identify.procedures import (
    CONSTANT_SPEEDS, DEFAULT_VOLTAGES, FRICTION_RUNS, Experiment, FrictionExperiment, ValveExperiment, fill_time,
    simulate_friction_experiment, simulate_valve_experiment,
)
from pneumo_cli.identify.recordings import (
    RECORDING_FORMAT, Recording, Table, load_recording, read_log, read_table, resolve_system, sample_rate, zero_phase,
)
from pneumo_cli.identify.validate import Validation, plot_validation, validate_model
from pneumo_cli.identify.valves import (
    CHAMBER_OF_VALVE, CHARGING, PARTNER, FlowMeasurement, FlowSamples, ModelFit, ValveIdentification, ValveRequest, bipolynomial,
    coverage_warnings, fit_bipolynomial, fit_sectional, flow_mesh, identify_valve, measure_valve_flow, plot_valve,
)
from pneumo_cli.identify.writing import block_yaml, calibration_block, friction_block, valve_block, write_block, write_overlay

__all__ = [
    "ADC_RAIL_V", "FitStats", "LinearFit", "SensorCalibration", "SensorFit", "adc_rail_V", "calibrate_linear", "calibrate_sensors",
    "read_calibration_table", "read_sensor_points", "write_calibration_table",
    "FrictionIdentification", "FrictionMap", "FrictionRequest", "FrictionSamples", "FrictionSampling", "bin_friction", "fit_stribeck", "friction_samples",
    "identify_friction", "initial_guess", "plot_friction", "stribeck", "velocity_bin_edges",
    "CONSTANT_SPEEDS", "DEFAULT_VOLTAGES", "FRICTION_RUNS", "Experiment", "FrictionExperiment", "ValveExperiment",
    "fill_time", "simulate_friction_experiment", "simulate_valve_experiment",
    "RECORDING_FORMAT", "Recording", "Table", "load_recording", "read_log", "read_table", "resolve_system", "sample_rate", "zero_phase",
    "Validation", "plot_validation", "validate_model",
    "CHAMBER_OF_VALVE", "CHARGING", "PARTNER", "FlowMeasurement", "FlowSamples", "ModelFit", "ValveIdentification", "ValveRequest",
    "bipolynomial", "coverage_warnings",
    "fit_bipolynomial", "fit_sectional", "flow_mesh", "identify_valve", "measure_valve_flow", "plot_valve",
    "block_yaml", "calibration_block", "friction_block", "valve_block", "write_block", "write_overlay",
]
