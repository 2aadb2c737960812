"""Plots: every figure is written as a real PNG with content; the loop band matches
python-control on the paper's loop; bad data gives one clear error and no file."""

from __future__ import annotations

import dataclasses
import itertools
import math

import control
import numpy as np
import pytest

from bench import plots
from bench.errors import EXIT_USAGE

# The paper's DVD actuator (eq. 14), driver gain, weight (15) and controller (16).
K, ALPHA, BETA, KV = 574.0, 420.0, 179000.0, 2.5
W15 = control.tf([2.7e3, 4.24e5, 1.07e7], [1.0, 942.5, 2.84e5, 2.68e7])
C16 = control.tf([1.9e5, 6.7e9, 2.3e13, 1.1e16], [1.0, 1.5e5, 3.3e9, 1.6e13, 5.6e15])
F = np.logspace(0, 5, 400)
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def plant(k=K, alpha=ALPHA, beta=BETA):
    return control.tf([KV * k, 0.0], [1.0, alpha, beta])


def box_plants():
    """The nominal plant and the 8 vertices of the +-10 % box."""
    corners = itertools.product((0.9, 1.1), repeat=3)
    return [plant()] + [plant(K * a, ALPHA * b, BETA * c) for a, b, c in corners]


def assert_png_with_content(path, min_width=600):
    import struct
    import zlib

    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    width, height = struct.unpack(">II", data[16:24])  # the IHDR chunk comes first
    assert width >= min_width and height >= 300
    # not blank: a drawn figure (lines, text, grid, fills) does not compress to almost nothing
    idat = b"".join(data[i + 8:i + 8 + struct.unpack(">I", data[i:i + 4])[0]]
                    for i in _chunks(data, b"IDAT"))
    raw = zlib.decompress(idat)
    assert len(idat) > 0.01 * len(raw)
    assert not list(path.parent.glob(".*.png"))  # no temporary left behind


def _chunks(data: bytes, kind: bytes):
    """Offsets of the PNG chunks of type ``kind``."""
    import struct

    i = 8
    while i < len(data):
        length = struct.unpack(">I", data[i:i + 4])[0]
        if data[i + 4:i + 8] == kind:
            yield i
        i += 12 + length


def seek_score(excursion_m_s: float = 2.5e-4, tolerance_m_s: float = 1e-3):
    """A seek test scored on synthetic captures: a 120 Hz track-following error and a
    raised-cosine move whose error is a sine of ``excursion_m_s``."""
    from bench.seek_test import SeekPlan, score_seek

    rate, rot = 20_000.0, 120.0
    tf = np.arange(int(4 * rate / rot)) / rate
    follow = 0.4e-3 + 1e-4 * np.cos(2 * np.pi * rot * tf)
    t = np.arange(int(30e-3 * rate)) / rate
    vr = np.where(t < 20e-3, 7.5e-3 * (1 - np.cos(2 * np.pi * t / 20e-3)), 0.0)
    vm = vr + 0.4e-3 - excursion_m_s * np.sin(2 * np.pi * 120 * t)
    plan = SeekPlan(tolerance_m_s=tolerance_m_s, design_limit_m_s=tolerance_m_s / 3)
    return score_seek(follow, rate, vm, vr, rate, rot, plan)


def figure_calls(tmp_path):
    """One call per figure, on synthetic but physically sized data (m/s, s, Hz)."""
    t = np.linspace(0.0, 2.5e-3, 1500)
    vr = np.where(t < 1.2e-3, 0.123 * (1 - np.cos(2 * np.pi * t / 1.2e-3)), 0.0)
    f = np.fft.rfftfreq(4096, 1 / 20000.0)
    spectrum = np.where(np.isclose(f % 120.0, 0.0, atol=3), 1e-3, 1e-6)
    loops = plots.loop_responses(C16, box_plants(), F)
    s = 2j * np.pi * F
    failing, designed, paper = seek_score(1.5e-3), seek_score(), seek_score(8 * 2.5e-4)
    g = np.asarray(box_plants()[0](s), dtype=complex).ravel()
    return {
        "disturbance_spectra": lambda p: plots.plot_disturbance_spectra(
            p, {7200: (f, spectrum), 3600: (f, spectrum / 2)},
            {7200: ([120.0, 240.0], [1e-3, 5e-4])}, disks={7200: 3}),
        "reference_profile": lambda p: plots.plot_reference_profile(
            p, t, vr, tracks=200, track_pitch_m=0.74e-6),
        "lmin_weight": lambda p: plots.plot_lmin_weight(
            p, F, 0.5 * np.abs(W15(s)), W15(s), loop=loops[0], rotation_hz=[60.0, 120.0]),
        "loop_bode": lambda p: plots.plot_loop_bode(p, F, loops, weight=W15(s)),
        "gain_adjustment": lambda p: plots.plot_gain_adjustment(
            p, [8.3, -2.1, 0.4, 0.03], [1.0, 0.55, 0.63, 0.625], frequency_hz=1170.0),
        "seek": lambda p: plots.plot_seek(p, failing),
        "seek_comparison": lambda p: plots.plot_seek_comparison(
            p, {"designed": designed, "paper (16)": paper}),
        "sweep_bode": lambda p: plots.plot_sweep_bode(
            p, F[::20], g[::20] * 1.002, np.abs(g[::20]) * 1e-3, loops[0][::20] * 1.002,
            np.abs(loops[0][::20]) * 1e-3, models={"identified": (F, g, loops[0])},
            margins={"measured": {"phase_margin_deg": 54.0, "gain_margin_db": None,
                                  "crossover_hz": [1800.0]}},
            deviation={"identified": g[::20]}),
    }


def test_every_standard_figure_is_drawn(tmp_path):
    calls = figure_calls(tmp_path)
    assert set(calls) == set(plots.FIGURES)  # every captioned figure has a plot function
    for stem, call in calls.items():
        out = call(tmp_path / "figures" / f"{stem}.png")
        assert out == tmp_path / "figures" / f"{stem}.png"
        assert_png_with_content(out)


def test_loop_band_matches_python_control_on_the_paper_loop():
    plants = box_plants()
    band = plots.loop_band(plots.loop_responses(C16, plants, F))
    omega = 2 * np.pi * F
    s_mags = []
    t_mags = []
    for p in plants:
        L = C16 * p
        s_mags.append(control.frequency_response(control.feedback(1, L), omega).magnitude)
        t_mags.append(control.frequency_response(control.feedback(L, 1), omega).magnitude)
    s_mags = np.squeeze(np.array(s_mags))
    t_mags = np.squeeze(np.array(t_mags))
    np.testing.assert_allclose(band["S"][0], s_mags.min(0), rtol=1e-8)
    np.testing.assert_allclose(band["S"][1], s_mags.max(0), rtol=1e-8)
    np.testing.assert_allclose(band["T"][1], t_mags.max(0), rtol=1e-8)
    # the nominal plant lies inside its own band
    nominal_s = s_mags[0]
    assert np.all(band["S"][0] <= nominal_s + 1e-12) and np.all(nominal_s <= band["S"][1] + 1e-12)
    # the paper's design meets ||W S|| < 1 on every vertex: |S| below 1/|W| at every frequency
    w = np.abs(W15(1j * omega))
    assert np.max(band["S"][1] * w) < 1.0


def test_loop_responses_of_a_discrete_controller_follow_control():
    # a well-conditioned low-rate example: what is tested is the z = exp(j w dt) evaluation
    dt = 1e-4
    cd = control.c2d(control.tf([50.0, 2e4], [1.0, 3e3]), dt, method="tustin")
    pd = control.c2d(plant(), dt, "zoh")
    f = np.logspace(1, math.log10(0.45 / dt), 50)
    ours = plots.loop_responses(cd, [pd], f)[0]
    ref = control.frequency_response(cd * pd, 2 * np.pi * f)
    np.testing.assert_allclose(ours, np.squeeze(ref.complex), rtol=1e-9)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda p: plots.plot_seek(p, dataclasses.replace(
            seek_score(), velocity_m_s=np.zeros(2))), "velocity_m_s has 2 points"),
        (lambda p: plots.plot_seek(p, object()), "not a scored seek test"),
        (lambda p: plots.plot_seek_comparison(
            p, {"a": seek_score(), "b": seek_score(tolerance_m_s=2e-3)}),
         "scored against different limits"),
        (lambda p: plots.plot_lmin_weight(p, [0.0, 10.0], [1, 1], [1, 1]),
         "frequency_hz must be > 0"),
        (lambda p: plots.plot_gain_adjustment(p, [1.0, math.nan], [1.0, 0.9]),
         "phase_error_deg holds 1 non-finite"),
        (lambda p: plots.plot_disturbance_spectra(p, {}), "spectra is empty"),
        (lambda p: plots.plot_loop_bode(p, [1.0, 2.0], np.ones((2, 3))),
         r"loops must have shape \(plants, 2\)"),
    ],
)
def test_bad_data_is_refused_with_one_line_and_no_file(tmp_path, call, message):
    path = tmp_path / "fig.png"
    with pytest.raises(plots.PlotError, match=message) as info:
        call(path)
    assert info.value.exit_code == EXIT_USAGE
    assert not path.exists() and not list(tmp_path.iterdir())


def test_only_png_names_are_accepted(tmp_path):
    with pytest.raises(plots.PlotError, match="use a .png file name"):
        plots.plot_gain_adjustment(tmp_path / "gain.svg", [1.0], [1.0])


def test_importing_plots_does_not_import_matplotlib():
    import subprocess
    import sys

    code = "import sys, bench.plots; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
