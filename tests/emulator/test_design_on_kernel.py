"""A controller realized by design/ runs on the emulated board exactly as design/ predicts."""

from __future__ import annotations

import control
import numpy as np

from design.discretize import tustin
from design.fixedpoint import realize, run_cascade
from emulator import Drive
from protocol.dsp_format import FixedPointController

from .df1_reference import board_error


def test_papers_controller_realized_by_design_runs_bit_exactly(scenario):
    """Eq. (16), Tustin at 500 kHz, realized in FSQ29-DF1 by design.fixedpoint: the kernel's
    DAC codes equal design's integer reference cascade, sample for sample."""
    c16 = control.tf([1.9e5, 6.7e9, 2.3e13, 1.1e16],
                     [1, 1.5e5, 3.3e9, 1.6e13, 5.6e15])
    d = tustin(c16, scenario.dsp.loop_rate_hz)
    q = realize(d.zeros, d.poles, d.gain).controller
    board = FixedPointController(q.sections, q.shifts, q.gain)
    drive = Drive(scenario)
    drive.set_controller(board)
    cap = drive.run(20000, "inject", injection_hz=850.0, injection_m_s=3e-3)
    predicted, _ = run_cascade(q, board_error(cap))
    assert q.n_sections == 2
    assert np.array_equal(cap.codes["dac"], predicted)
    assert np.abs(cap.codes["dac"]).max() > 100          # the loop really exercised it
