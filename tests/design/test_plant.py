"""The actuator model, its uncertainty box and the norm-bounded form of eq. (8)."""

import itertools

import control
import numpy as np
import pytest

from design import Actuator, Bounds, DesignError, Plant


@pytest.fixture
def plant() -> Plant:
    nominal = Actuator(574.0, 420.0, 179000.0)
    return Plant(nominal, Bounds.relative(nominal, 0.1), kv=2.5, driver_cutoff_hz=50e3)


def test_actuator_response_matches_the_formula_of_eq_1():
    act = Actuator(574.0, 420.0, 179000.0)
    f = np.array([1.0, 67.3, 1000.0])
    s = 2j * np.pi * f
    expect = 574.0 * s / (s**2 + 420.0 * s + 179000.0)
    np.testing.assert_allclose(act.freqresp(f), expect, rtol=1e-12)
    np.testing.assert_allclose(act.tf()(s), expect, rtol=1e-10)
    # resonance of eq. (14): sqrt(179000)/(2 pi) = 67.34 Hz, peak gain k/alpha = 1.367 (m/s)/A
    assert act.resonance_hz == pytest.approx(67.335, abs=1e-3)
    assert abs(act.freqresp(np.array([act.resonance_hz]))[0]) == pytest.approx(574 / 420)


def test_plant_includes_kv_and_optionally_the_driver_pole(plant):
    f = np.array([100.0, 50e3])
    p = plant.nominal.freqresp(f)
    np.testing.assert_allclose(plant.freqresp(f), 2.5 * p)
    with_driver = plant.freqresp(f, driver=True)
    # at the 50 kHz corner the driver costs 3 dB and 45 degrees
    assert abs(with_driver[1] / (2.5 * p[1])) == pytest.approx(2**-0.5)
    assert np.angle(with_driver[1] / p[1], deg=True) == pytest.approx(-45.0)
    s = 2j * np.pi * f
    np.testing.assert_allclose(plant.tf(driver=True)(s), with_driver, rtol=1e-9)


def test_vertices_are_the_eight_corners(plant):
    corners = {(a.k, a.alpha, a.beta) for a in plant.vertices()}
    assert len(corners) == 8
    for k in (516.6, 631.4):
        for alpha in (378.0, 462.0):
            for beta in (161100.0, 196900.0):
                assert any(np.allclose(c, (k, alpha, beta)) for c in corners)


def test_samples_stay_in_the_box_and_are_reproducible(plant):
    a = plant.samples(200, seed=3)
    assert a == plant.samples(200, seed=3)
    assert a != plant.samples(200, seed=4)
    ks = np.array([x.k for x in a])
    assert ks.min() >= 516.6 and ks.max() <= 631.4
    assert ks.max() - ks.min() > 0.8 * 114.8  # covers the box, not a point


def test_norm_bounded_form_reproduces_every_member_of_the_box(plant):
    nb = plant.norm_bounded()
    rng = np.random.default_rng(1)
    f = np.logspace(0, 5, 50)
    s = 2j * np.pi * f
    deltas = [np.array(d) for d in itertools.product((-1.0, 1.0), repeat=3)]  # the 8 vertices
    deltas += list(rng.uniform(-1, 1, (5, 3)))
    for d in deltas:
        sys = nb.system(d)
        got = np.array([complex(control.evalfr(sys, x)) for x in s])
        act = plant.actuator(d)
        want = plant.kv * act.k * s / (s * s + act.alpha * s + act.beta)  # K_v P, eq. (1)
        np.testing.assert_allclose(got, want, rtol=1e-12)


def test_each_coefficient_is_split_evenly_between_its_input_and_output_map(plant):
    nb = plant.norm_bounded()
    for scale, ts in ((None, 1.0), (np.array([8.0, 0.25]), 1e3)):
        H, E, F = nb.split(scale, ts)
        ef = np.hstack([E, F])
        np.testing.assert_allclose(np.linalg.norm(H, axis=0), np.linalg.norm(ef, axis=1),
                                   rtol=1e-12)
    # the three products are of one size for the paper's drive (within a factor of 1.5)
    assert nb.magnitudes.max() / nb.magnitudes.min() < 1.5


def test_scaled_plant_after_gain_adjustment(plant):
    p2 = plant.scaled(1.6)
    assert p2.nominal.k == pytest.approx(574.0 * 1.6)
    assert p2.bounds.k == pytest.approx(57.4 * 1.6)
    assert (p2.nominal.alpha, p2.nominal.beta) == (420.0, 179000.0)


@pytest.mark.parametrize("bad", [
    dict(k=-1.0), dict(alpha=0.0), dict(beta=float("nan")),
])
def test_bad_actuator_is_refused_naming_the_coefficient(bad):
    args = dict(k=574.0, alpha=420.0, beta=179000.0) | bad
    name = next(iter(bad))
    with pytest.raises(DesignError, match=name):
        Actuator(**args)


def test_box_reaching_zero_is_refused():
    with pytest.raises(DesignError, match="alpha"):
        Plant(Actuator(574.0, 420.0, 179000.0), Bounds(10.0, 420.0, 10.0), kv=2.5)
