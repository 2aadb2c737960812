"""The emulated fine seek board: physics kernel (actuator, driver, disk, ADC, fixed-point
DSP loop) and, on top of it, the board's XCP firmware model.

Imports protocol/ only.
"""
