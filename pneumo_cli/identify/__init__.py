"""Identification of the plant from recordings (thesis chapter 3): sensor calibration (3.2.2),
valve mass flow (3.4.1–3.4.2) with its bipolynomial surface (3.4.9), and friction (3.5).

Every function here works on plain numpy columns (a run folder's ``log.csv`` read back, or any
recording with the same column names), is callable from a notebook, and raises a one-line
:class:`~pneumo_cli.errors.PneumoError` naming the file and what was expected on bad input. The
``pneumo identify`` commands are thin layers on top.

Decisions on what the thesis leaves open (each is a keyword argument):

* Signals. The thesis differentiates the *raw* measurements, filtered offline with a zero-phase
  Butterworth filter (``filtfilt``). A run folder records both the raw sensor volts (``y_V``,
  ``pa_V``, ``pb_V``) and the loop's estimate (``y``, ``pa``, ``pb``: after the causal low-pass
  in ``sensors.mode: full``). ``signals="raw"`` (the default when the volts are there) converts the
  volts with the calibration of the profile the run was recorded with (its ``profile.yaml``);
  ``"estimate"`` takes the estimate columns, ``"true"`` a simulator's true state.
* Filtering. ``scipy.signal.butter`` in second-order sections and ``sosfiltfilt`` (filtfilt
  without the round-off of the transfer-function form at low cut-offs), odd extension at the ends
  (a ramp continues as a ramp, so a segment that starts with a steep rise is not bent over) about
  a fitted end value (see :func:`zero_phase`). 6th order for the valve pressures, as 3.4.1; 4th
  for the friction signals (3.5 gives no order).
  The cut-off is a parameter, as the thesis tuned it per data set.
* Valve flow mesh. 3.4.2.2 fits the surface after "down-sampling at a series of fixed pressure
  points by linear interpolation": each constant-voltage segment is interpolated at pressure
  points ``pressure_step`` apart, so that a slow approach to the final pressure does not outweigh
  the fast start. Samples with a flow below ``min_flow_fraction`` of the experiment's largest flow
  are left out: there the valve has shut (the final pressure P_f of 3.4.6) and the physical model
  is the clipped surface (zero), which a polynomial cannot follow.
* Friction. 3.5.3 holds while the piston slides and is not touching an end stop: samples within
  ``stop_margin`` of an end stop or slower than ``min_speed`` are left out, and so are their
  neighbours within three (end stop) and one and a half (stuck) periods of the cut-off: the
  zero-phase filter spreads an impact's force, and the step in acceleration when the piston
  sticks, over about that. Default cut-off 40 Hz: on the simulator it recovers the parameters both
  from exact signals and with the sensor noise of 3.2.3 (``sensors.mode: full``). Velocity bins: 1 mm/s wide below 0.01 m/s (the thesis's "smaller interval size ... for a
  better Stribeck velocity estimation"), 10 mm/s above, up to 0.4 m/s, on both signs.
"""

from pneumo_cli.identify.calibration import *  # noqa: F401,F403
from pneumo_cli.identify.recordings import *  # noqa: F401,F403
from pneumo_cli.identify.valves import *  # noqa: F401,F403
from pneumo_cli.identify.friction import *  # noqa: F401,F403
from pneumo_cli.identify.procedures import *  # noqa: F401,F403
from pneumo_cli.identify.writing import *  # noqa: F401,F403
