"""design.json read back as python-control objects, and the .mat file other tools read
(design/designfile.py). Each file is opened with its reference reader: ``json`` for
design.json, ``scipy.io.loadmat`` for the .mat file."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest
import scipy.io

from design.designfile import MAT_VARIABLES, DesignFileError, LoadedDesign, load, write_mat
from design.fixedpoint import BoardFormat
from design.identify import identify
from design.sweep import SweepResult
from tests.design.test_identify import NOMINAL_PLANT
from tests.design.test_sweep import FACTORY, FMT, FS, TRUE, SyntheticBoard

W_NUM = [0.4, 2.0e3, 1.0e6]
W_DEN = [1.0, 1.0e3, 2.5e5]


def _factory_continuous() -> control.TransferFunction:
    wz, wp, wr = (2 * math.pi * f for f in (100.0, 20.0, 10e3))
    return control.tf(3.5 * wr * np.array([1.0, wz]), np.polymul([1.0, wp], [1.0, wr]))


def _design_dict() -> dict:
    """What ``DesignResult.to_dict()`` writes (docs/design_steps.md), for the factory
    controller: its continuous prototype and the integers the board holds."""
    c = _factory_continuous()
    ss = control.ss(c)
    return {
        "weight": {"num": W_NUM, "den": W_DEN},
        "k_c": 1.6,
        "controller": {
            "num": np.ravel(c.num[0][0]).tolist(), "den": np.ravel(c.den[0][0]).tolist(),
            "order": 2, "gamma": 0.9, "lambda": 1.4, "robust_gamma_worst": 0.8,
            "gamma_w": 0.7, "crossover_hz": [1.0, 800.0], "phase_margin_deg": 80.0,
            "gain_margin_db": None, "peak_controller_gain": 17.5,
            "state_space": {"A": ss.A.tolist(), "B": ss.B.tolist(), "C": ss.C.tolist(),
                            "D": ss.D.tolist()},
        },
        "discrete": {
            "rate_hz": FS, "prewarp_hz": 800.0, "method": "tustin-prewarped-zpk",
            "sections": FACTORY.sections.tolist(), "shifts": FACTORY.shifts.tolist(),
            "gain": FACTORY.gain, "format": BoardFormat().to_dict(),
        },
        "quantized_check": {"ws_float": 0.7, "ws_quantized": 0.7},
    }


@pytest.fixture()
def design_json(tmp_path):
    p = tmp_path / "design.json"
    p.write_text(json.dumps(_design_dict(), indent=2))
    return p


@pytest.fixture(scope="module")
def identified():
    """An identification of a synthetic measured plant (frequency-domain noise, 0.1 %)."""
    rng = np.random.default_rng(2)
    loop = SyntheticBoard().loop()
    f = np.geomspace(20, 20e3, 31)
    g = loop.plant_response(f)
    sd = 1e-3 * np.abs(g)
    g = g + sd * (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)) / np.sqrt(2)
    c = loop.controller_response(f)
    lo = c * g
    t = lo / (1 + lo)
    res = SweepResult(f, t, sd, 1 - t, sd, lo, sd, g, sd, c, np.ones(f.size), "uf", FS)
    return res, identify(res, NOMINAL_PLANT, FMT, FACTORY, secondary_mode=False)


def _f():
    return np.array([10.0, 100.0, 1000.0, 10e3])


def test_load_gives_the_design_as_python_control_objects(design_json):
    d = load(design_json)
    assert isinstance(d, LoadedDesign)
    assert isinstance(d.controller, control.StateSpace) and d.controller.isctime()
    assert isinstance(d.controller_tf, control.TransferFunction)
    s = 2j * np.pi * _f()
    want = np.squeeze(_factory_continuous()(s))
    np.testing.assert_allclose(np.squeeze(d.controller(s)), want, rtol=1e-9)
    np.testing.assert_allclose(np.squeeze(d.controller_tf(s)), want, rtol=1e-12)
    np.testing.assert_allclose(np.squeeze(d.weight(s)),
                               np.polyval(W_NUM, s) / np.polyval(W_DEN, s), rtol=1e-12)
    assert d.k_c == 1.6 and d.rate_hz == FS and d.fmt == BoardFormat()


def test_the_discrete_controller_is_the_one_the_integers_make(design_json):
    d = load(design_json)
    np.testing.assert_array_equal(d.quantized.sections, FACTORY.sections)
    np.testing.assert_array_equal(d.quantized.shifts, FACTORY.shifts)
    assert d.quantized.gain == FACTORY.gain
    z = np.exp(2j * np.pi * _f() / FS)
    zz, pp, kk = FACTORY.zpk_phys()
    want = kk * np.prod(z[:, None] - zz, axis=1) / np.prod(z[:, None] - pp, axis=1)
    for sys, rtol in ((d.discrete_ss, 1e-9), (d.discrete_tf, 1e-6)):
        assert sys.dt == pytest.approx(1 / FS)
        np.testing.assert_allclose(np.squeeze(sys(z)), want, rtol=rtol)
    np.testing.assert_allclose(d.discrete_sos, FACTORY.sos_phys())


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d["discrete"].pop("sections"), "has no discrete.sections"),
    (lambda d: d["controller"].pop("num"), "has no controller.num"),
    (lambda d: d["discrete"]["format"].update(bogus=1), "unknown board format key"),
    (lambda d: d["discrete"].update(rate_hz=250e3), "differs from the format"),
    (lambda d: d["discrete"].update(shifts=[40]), "shift is outside"),
])
def test_a_broken_design_json_is_one_clear_error(tmp_path, mutate, match):
    d = _design_dict()
    mutate(d)
    p = tmp_path / "design.json"
    p.write_text(json.dumps(d))
    with pytest.raises(DesignFileError, match=match):
        load(p)


def test_missing_or_unreadable_files_are_design_file_errors(tmp_path):
    with pytest.raises(DesignFileError, match="no design file"):
        load(tmp_path / "absent.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(DesignFileError, match="not valid JSON"):
        load(bad)
    other = tmp_path / "design.txt"
    other.write_text("{}")
    with pytest.raises(DesignFileError, match=r"\.json or \.mat"):
        load(other)


def test_mat_file_opens_in_scipy_with_matlab_names(tmp_path, design_json, identified):
    res, ident = identified
    path = write_mat(tmp_path / "design", json.loads(design_json.read_text()), ident, res)
    assert path.suffix == ".mat"
    m = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    names = {k for k in m if not k.startswith("__")}
    assert names <= set(MAT_VARIABLES)
    assert all(n.isidentifier() and len(n) <= 31 for n in names)       # MATLAB identifiers
    c = _factory_continuous()
    np.testing.assert_allclose(m["C_num"], np.ravel(c.num[0][0]))
    np.testing.assert_allclose(m["C_den"], np.ravel(c.den[0][0]))
    ss = control.ss(m["C_A"], np.atleast_2d(m["C_B"]).reshape(-1, 1),
                    np.atleast_2d(m["C_C"]), np.atleast_2d(m["C_D"]))
    s = 2j * np.pi * _f()
    np.testing.assert_allclose(np.squeeze(ss(s)), np.squeeze(c(s)), rtol=1e-9)
    np.testing.assert_allclose(m["W_num"], W_NUM)
    # the board's registers, bit for bit and in their widths
    raw = scipy.io.loadmat(path)
    assert raw["Q_sections"].dtype == np.int32 and raw["Q_shifts"].dtype == np.int8
    assert raw["Q_gain"].dtype == np.int32 and raw["C_num"].shape == (1, 2)   # a row
    np.testing.assert_array_equal(np.atleast_2d(m["Q_sections"]), FACTORY.sections)
    assert int(m["Q_gain"]) == FACTORY.gain and int(m["Q_shifts"]) == -6
    assert m["Q_format"].loop_rate_hz == FS and m["Q_format"].name == "FSQ29-DF1"
    assert m["Ts"] == pytest.approx(2e-6)
    np.testing.assert_allclose(np.atleast_2d(m["Cd_sos"]), FACTORY.sos_phys())
    # the identified plant
    fit = ident.fit
    assert m["id_k"] == fit.actuator.k and m["id_beta"] == fit.actuator.beta
    np.testing.assert_allclose(m["id_ci"][0], fit.parameters["k"].ci)
    assert m["id_Kc"] == pytest.approx(ident.k_c.value)
    assert m["id_mode"].size == 0
    np.testing.assert_allclose(m["id_P_num"], [fit.actuator.k, 0.0])
    np.testing.assert_allclose(m["id_P_den"], [1.0, fit.actuator.alpha, fit.actuator.beta])
    gd = control.ss(m["id_Gd_A"], m["id_Gd_B"].reshape(-1, 1), np.atleast_2d(m["id_Gd_C"]),
                    np.atleast_2d(m["id_Gd_D"]), m["Ts"])
    z = np.exp(2j * np.pi * res.freq_hz / FS)
    np.testing.assert_allclose(np.squeeze(gd(z)), res.G, rtol=0.01)   # it fits the data
    # the measurement
    np.testing.assert_allclose(m["meas_G"], res.G)
    np.testing.assert_allclose(m["meas_f_hz"], res.freq_hz)


def test_mat_file_reads_back_as_the_same_design(tmp_path, design_json):
    a = load(design_json)
    b = load(write_mat(tmp_path / "d.mat", a))
    s = 2j * np.pi * _f()
    np.testing.assert_allclose(np.squeeze(b.controller(s)), np.squeeze(a.controller(s)),
                               rtol=1e-12)
    np.testing.assert_allclose(np.squeeze(b.weight(s)), np.squeeze(a.weight(s)), rtol=1e-12)
    np.testing.assert_array_equal(b.quantized.sections, a.quantized.sections)
    assert b.quantized.gain == a.quantized.gain and b.fmt == a.fmt and b.k_c == a.k_c


def test_identified_true_plant_is_in_the_mat_file(tmp_path, design_json, identified):
    res, ident = identified
    m = scipy.io.loadmat(write_mat(tmp_path / "x.mat", load(design_json), ident),
                         squeeze_me=True)
    assert m["id_k"] == pytest.approx(TRUE.k, rel=0.01)
    assert m["id_alpha"] == pytest.approx(TRUE.alpha, rel=0.01)
    assert "meas_G" not in m                                           # no sweep given


def test_reads_what_the_design_pipeline_writes(tmp_path):
    """The contract with design/pipeline.py: its design.json, through json, loads as the same
    controller (continuous, and discrete as the board's integers make it)."""
    from design.config import DesignConfig
    from design.discretize import zpk_response
    from design.pipeline import run_design

    result = run_design(DesignConfig.default())
    p = tmp_path / "design.json"
    p.write_text(json.dumps(result.to_dict()))
    d = load(p)
    s = 2j * np.pi * _f()
    np.testing.assert_allclose(np.squeeze(d.controller(s)),
                               np.squeeze(result.synthesis.controller(s)), rtol=1e-9)
    np.testing.assert_allclose(np.squeeze(d.weight(s)), np.squeeze(result.weight(s)),
                               rtol=1e-9)
    z = np.exp(2j * np.pi * _f() / FS)
    np.testing.assert_allclose(np.squeeze(d.discrete_ss(z)),
                               zpk_response(*result.realization.controller.zpk_phys(), z),
                               rtol=1e-6)
    m = scipy.io.loadmat(write_mat(tmp_path / "design.mat", result.to_dict()), squeeze_me=True)
    np.testing.assert_array_equal(np.atleast_2d(m["Q_sections"]),
                                  result.realization.controller.sections)
