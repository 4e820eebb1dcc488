"""Steady-window detection of discharge curves, on curves with a known answer."""
import numpy as np
import pandas as pd
import pytest

from wrapper.analysis import steady_rate


def curve(rate=0.05, t_open=0.3, t_ramp=0.05, total=0.06, t_end=2.0, dt=0.005, noise=0.0, seed=0):
    """Zero until t_open, a quadratic start-up over t_ramp, then `rate` until `total` has left."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, t_end, dt)
    s = np.clip(t - t_open, 0, None)
    m = np.where(s < t_ramp, rate * s**2 / (2 * t_ramp), rate * (s - t_ramp / 2))
    m = np.minimum(m, total)
    m = np.maximum.accumulate(m + noise * rng.standard_normal(len(t)))
    return pd.DataFrame({"time": t, "mass_out": m, "count_out": m / 1e-4})


def test_emptied_hopper_rate_exact():
    r = steady_rate(curve())
    assert r.emptied
    # 1e-9 relative: a noiseless linear window, only the start-up excluded; least squares is exact.
    assert r.rate == pytest.approx(0.05, rel=1e-9)
    assert 0.3 + 0.05 <= r.t_start and r.t_end <= 0.3 + 0.025 + 0.06 / 0.05


def test_still_flowing_uses_record_end():
    r = steady_rate(curve(total=1.0, t_end=1.0))
    assert not r.emptied and r.t_end == pytest.approx(0.995)
    assert r.rate == pytest.approx(0.05, rel=1e-9)


def test_noisy_rate_within_its_error():
    rates = [steady_rate(curve(noise=2e-4, seed=s)) for s in range(20)]
    # The true rate lies within 3 standard errors for (nearly) all seeds: the
    # block error is an honest uncertainty, not a decoration.
    inside = sum(abs(r.rate - 0.05) <= 3 * r.stderr for r in rates)
    assert inside >= 18
    assert all(r.stderr > 0 for r in rates)


def test_nothing_discharged_is_an_error():
    with pytest.raises(ValueError):
        steady_rate(curve(rate=0.0))


def test_seed_mean_tolerance_from_spread():
    from wrapper.compare import seed_mean_row

    same = seed_mean_row({"liggghts": [1.0, 1.1, 0.9], "reference": [1.05, 0.95, 1.0], "seeds": [1, 2, 3]})
    # sigma = 0.1 and 0.05 over 3 seeds: 2 * sqrt(0.01/3 + 0.0025/3) = 0.129 (relative to 1.0).
    assert same["tolerance"] == pytest.approx(2 * np.sqrt(0.01 / 3 + 0.0025 / 3), rel=1e-12)
    assert same["passed"] is True
    apart = seed_mean_row({"liggghts": [1.0, 1.01, 0.99], "reference": [1.2, 1.21, 1.19], "seeds": [1, 2, 3]})
    assert apart["passed"] is False  # 20 % apart with a 1 % spread must not pass
    assert seed_mean_row({"liggghts": [1.0, None], "reference": [1.0, 1.1], "seeds": [1, 2]}) is None


def test_beverloo_formula_and_fit():
    from wrapper.analysis import beverloo_rate, fit_beverloo_c

    d, rho = 0.003, 1500.0
    # Hand value: 0.58 * 1500 * sqrt(9.81) * (0.018 - 1.4 * 0.003)^2.5
    assert beverloo_rate(0.018, d, rho) == pytest.approx(0.58 * 1500 * 9.81**0.5 * 0.0138**2.5, rel=1e-12)
    assert beverloo_rate(0.004, d, rho) == 0.0  # under k diameters: no flow
    orifices = [0.012, 0.015, 0.018, 0.021]
    rates = [beverloo_rate(o, d, rho, c=0.63) for o in orifices]
    # Noise-free data generated with C = 0.63: the least-squares C is exact to rounding.
    assert fit_beverloo_c(orifices, rates, d, rho) == pytest.approx(0.63, rel=1e-12)


def test_bulk_density_of_a_lattice():
    from wrapper.analysis import bed_bulk_density
    from wrapper.bedgen import lattice_bed

    pos, lo, hi = lattice_bed(16 * 16 * 31, 0.001, overlap=0.0)  # 31 complete 16 x 16 layers
    radii = np.full(len(pos), 0.001)
    area = (hi[0] - lo[0]) * (hi[1] - lo[1])
    rho_b = bed_bulk_density(1.0, pos, radii, 2500.0, area, 0.0)
    # A simple-cubic packing has solid fraction pi/6 = 0.5236; 1e-2: the lateral
    # jitter (0.1 % of a spacing) and the box edge at half a spacing beyond the
    # last centres change it by well under that.
    assert rho_b / 2500.0 == pytest.approx(np.pi / 6, rel=1e-2)


def test_packing_fraction_counts_the_interior():
    from wrapper.analysis import bed_packing_fraction
    from wrapper.scene import scene_from_dict
    from helpers import case_dict

    scene = scene_from_dict(case_dict("packing_box"))  # plane walls only: the box estimate
    rng = np.random.default_rng(7)
    n, r, side = 40000, 0.0005, 0.1
    pos = rng.uniform(0.0, side, size=(n, 3))  # uniform centres: any interior box holds a
    phi = bed_packing_fraction(scene, pos, np.full(n, r))  # binomial share of them
    expected = n * 4 / 3 * np.pi * r**3 / side**3
    # 2 %: ~34,000 centres fall inside the measuring box, a binomial relative spread
    # of 0.5 %; the free-surface cut at the 95th percentile moves it by less.
    assert phi == pytest.approx(expected, rel=0.02)


def test_time_to_empty():
    from wrapper.analysis import time_to_empty

    d = curve(total=0.06, t_end=3.0)
    t = time_to_empty(d, 0.06, 0.3)
    # 0.99 * 0.06 kg at 0.05 kg/s after a 0.025 s start-up loss, on a 5 ms grid.
    assert t == pytest.approx(0.99 * 0.06 / 0.05 + 0.025, abs=0.006)
    assert time_to_empty(curve(total=1.0, t_end=1.0), 1.0, 0.3) is None
