"""pneumo: modelling, simulation, identification and control of servo-pneumatic actuators."""

__version__ = "0.1.0"
