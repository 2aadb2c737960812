"""The emulated fine seek board: physics kernel (actuator, driver, disk, ADC, fixed-point
DSP loop) and, on top of it, the board's XCP firmware model.

Imports protocol/ only.

Public API of the physics side (docs/emulator.md)::

    from emulator import Scenario, Drive, simulate, Capture, factory_controller
    sc = Scenario.default()
    cap = simulate(sc, 0.1, mode="inject", injection_hz=700.0, injection_m_s=2e-3)
"""

from emulator.capture import Capture
from emulator.disturbance import DiskHarmonics, disk_harmonics
from emulator.drive import MODES, Drive, simulate
from emulator.errors import EmulatorError, ScenarioError
from emulator.factory import controller_tf, factory_controller, factory_controller_tf
from emulator.profile import reference_unit_m, seek_profile
from emulator.scenario import Scenario

__all__ = [
    "MODES",
    "Capture",
    "DiskHarmonics",
    "Drive",
    "EmulatorError",
    "Scenario",
    "ScenarioError",
    "controller_tf",
    "disk_harmonics",
    "factory_controller",
    "factory_controller_tf",
    "reference_unit_m",
    "seek_profile",
    "simulate",
]
