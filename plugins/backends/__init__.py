"""Backends: where the loop reads sensors and writes valve voltages."""
