"""drake_pns.sensitivity: Wilson intervals, uni-modal fits, thresholds, the JSON file, the figure."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drake_pns import sensitivity as sens

ROOT = Path(__file__).resolve().parents[1]


def _gaussian_data(name="dynamic_friction", params=(0.95, 0.05, 0.3), trials=200, seed=0):
    levels = np.linspace(0.0, 1.2, 13)
    return sens.synthetic_data(
        name, levels, sens.UnimodalFit("gaussian", params), trials, np.random.default_rng(seed)
    )


def test_wilson_interval_hand_case():
    # 8 of 10 at 95%: centre (0.8 + z^2/20) / (1 + z^2/10), z = 1.95996 -> [0.4902, 0.9433]
    lo, hi = sens.wilson_interval(8, 10)
    assert lo == pytest.approx(0.49016, abs=1e-4) and hi == pytest.approx(0.94332, abs=1e-4)
    # 0 of 10: [0, (z^2/n) / (1 + z^2/n)] = [0, 0.27753]
    lo, hi = sens.wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.27753, abs=1e-4)


def test_interval_confidence_is_configurable():
    data = sens.SensitivityData("mass", [0.0, 0.5], [8, 3], [10, 10])
    lo95, hi95 = data.interval()
    lo90, hi90 = data.interval(confidence=0.90)
    assert np.all(lo95 < lo90) and np.all(hi90 < hi95)
    assert np.all((lo90 <= data.success_rate) & (data.success_rate <= hi90))


def test_data_rejects_bad_counts():
    with pytest.raises(ValueError, match="successes <= trials"):
        sens.SensitivityData("mass", [0.0], [5], [4])
    with pytest.raises(ValueError, match=">= 0"):
        sens.SensitivityData("mass", [-0.1], [1], [4])


def test_gaussian_threshold_matches_analytic_answer_from_binomial_samples():
    # g = a exp(-(eps - mu)^2 / (2 s^2)) reaches p * a at mu + s sqrt(-2 ln p) = 0.18771.
    # With 200 trials at 13 levels the fitted threshold's spread over seeds is 0.012 (99th
    # percentile of |error| over 100 seeds: 0.026), so 0.04 normalised units is a safe bound.
    a, mu, s, p = 0.95, 0.05, 0.3, 0.9
    data = _gaussian_data(params=(a, mu, s))
    fit = sens.fit_unimodal(data.levels, data.success_rate, "gaussian", data.trials)
    th = sens.threshold(fit, p)
    assert not th.saturated
    assert th.value == pytest.approx(mu + s * math.sqrt(-2.0 * math.log(p)), abs=0.04)
    assert fit(th.value) == pytest.approx(p * fit.peak()[1])


@pytest.mark.parametrize(
    "truth",
    [
        sens.UnimodalFit("gaussian", (0.9, 0.1, 0.25)),
        sens.UnimodalFit("gamma", (0.9, 3.0, -0.3, 0.15)),
        sens.UnimodalFit("beta", (0.85, 2.0, 6.0, -0.2)),
    ],
    ids=lambda f: f.family,
)
def test_each_family_fits_its_own_curve(truth):
    levels = np.linspace(0.0, 1.5, 16)
    fit = sens.fit_unimodal(levels, truth(levels), truth.family)
    grid = np.linspace(0.0, 1.5, 301)
    assert fit.rmse < 1e-6
    assert np.max(np.abs(fit(grid) - truth(grid))) < 1e-5
    assert sens.threshold(fit).value == pytest.approx(sens.threshold(truth).value, abs=1e-4)


def test_peak_is_the_maximum_over_nonnegative_errors():
    for f in (
        sens.UnimodalFit("gamma", (0.8, 3.0, -0.3, 0.15)),
        sens.UnimodalFit("beta", (0.7, 1.5, 8.0, -0.5)),
    ):
        eps_peak, g_peak = f.peak()
        grid = np.linspace(0.0, 2.0, 2001)
        assert g_peak == 0.8 if f.family == "gamma" else g_peak == 0.7
        assert np.max(f(grid)) == pytest.approx(g_peak, abs=1e-9)
        assert f(eps_peak) == pytest.approx(g_peak)


def test_closed_form_thresholds_of_gamma_and_beta():
    # gamma k = 1, loc = 0 is a exp(-eps / theta): eps* = -theta ln p
    gamma = sens.UnimodalFit("gamma", (0.9, 1.0, 0.0, 0.3))
    assert sens.threshold(gamma, 0.9).value == pytest.approx(-0.3 * math.log(0.9))
    # beta alpha = 1, loc = 0 on [0, 2] is a (1 - eps / 2)^(beta - 1): eps* = 2 (1 - p^(1/(beta-1)))
    beta = sens.UnimodalFit("beta", (0.9, 1.0, 5.0, 0.0))
    assert sens.threshold(beta, 0.8).value == pytest.approx(2.0 * (1.0 - 0.8**0.25))


def test_flat_curve_is_saturated_at_eps_max():
    flat = sens.UnimodalFit("gaussian", (0.9, 0.0, 10.0))  # g(2) / g(0) = exp(-0.02) > 0.9
    th = sens.threshold(flat, 0.9, eps_max=2.0)
    assert th.saturated and th.value == 2.0


def test_a_fit_peaking_beyond_the_measured_errors_is_saturated():
    # success rising over the whole range (the peak at eps = 5 > eps_max = 2): no decline to cut
    rising = sens.UnimodalFit("gaussian", (0.9, 5.0, 1.0))
    th = sens.threshold(rising, 0.9, eps_max=2.0)
    assert th.saturated and th.value == 2.0


def test_threshold_rejects_bad_p_and_zero_curves():
    with pytest.raises(ValueError, match="p must be"):
        sens.threshold(sens.UnimodalFit("gaussian", (0.9, 0.0, 0.3)), 1.0)
    with pytest.raises(ValueError, match="zero peak"):
        sens.threshold(sens.UnimodalFit("gaussian", (0.0, 0.0, 0.3)), 0.9)


def test_select_best_fit_picks_lowest_rmse():
    data = _gaussian_data()
    fits = [sens.fit_unimodal(data.levels, data.success_rate, f, data.trials) for f in sens.FAMILIES]
    best = sens.select_best_fit(data.levels, data.success_rate, data.trials)
    assert best.rmse == min(f.rmse for f in fits)


def test_sensitivity_thresholds_flags_saturated_property():
    sharp = _gaussian_data("com_y", (0.95, 0.0, 0.2))
    flat = _gaussian_data("static_friction", (0.9, 0.0, 20.0), trials=2000)
    with pytest.warns(UserWarning, match="static_friction.*saturated"):
        result = sens.sensitivity_thresholds([sharp, flat], families=("gaussian",))
    assert result.names == ("com_y", "static_friction")
    assert not result["com_y"].saturated and result["static_friction"].saturated
    assert result.thresholds[1] == 2.0 and result.thresholds[0] < 0.2


def _result(tmp_path):
    data = [_gaussian_data("mass", (0.9, 0.0, 0.4)), _gaussian_data("com_x", (0.95, 0.0, 0.2), seed=1)]
    result = sens.sensitivity_thresholds(data, families=("gaussian", "gamma"), meta={"task": "striking"})
    path = tmp_path / "sensitivity.json"
    sens.save_sensitivity(path, result)
    return result, path


def test_json_round_trip(tmp_path):
    result, path = _result(tmp_path)
    loaded = sens.load_sensitivity(path, names=("mass", "com_x"))
    assert loaded.names == result.names and loaded.p == 0.9 and loaded.meta == {"task": "striking"}
    np.testing.assert_array_equal(loaded.thresholds, result.thresholds)
    for a, b in zip(loaded.properties, result.properties):
        assert a.fit == b.fit
        np.testing.assert_array_equal(a.data.successes, b.data.successes)
    assert [p.name for p in tmp_path.iterdir()] == ["sensitivity.json"]  # no temp file left


def test_loading_for_other_properties_names_the_file(tmp_path):
    _, path = _result(tmp_path)
    with pytest.raises(ValueError, match=r"sensitivity\.json.*\['mass', 'com_x'\].*\['mass', 'com_y'\]"):
        sens.load_sensitivity(path, names=("mass", "com_y"))


def test_plot_script_writes_png(tmp_path):
    path, out = tmp_path / "synthetic.json", tmp_path / "sensitivity.png"
    subprocess.run(
        [
            sys.executable,
            str(ROOT / "analysis" / "plot_sensitivity.py"),
            str(path),
            "--write-synthetic",
            "--out",
            str(out),
        ],
        check=True,
        capture_output=True,
        cwd=ROOT,
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_threshold_beyond_the_measured_errors_is_flagged_saturated():
    import warnings

    from drake_pns.sensitivity import SensitivityData, sensitivity_thresholds

    levels = np.linspace(0.0, 1.0, 8)
    trials = np.full(8, 200)
    rates = np.linspace(0.4, 0.6, 8)  # rises over the whole measured range: no decline seen
    data = SensitivityData("com_y", levels, np.round(rates * trials).astype(int), trials)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        result = sensitivity_thresholds([data])
    assert result["com_y"].saturated


def test_decline_p_value_on_hand_computed_counts():
    # 68/120 at the two smallest errors vs 56/120 at the two largest: pooled 0.5167,
    # se = sqrt(0.5167 * 0.4833 * 2 / 120) = 0.06451, z = 0.1 / 0.06451 = 1.550, p = 0.0606.
    data = sens.SensitivityData(
        "static_friction",
        np.array([0.0, 0.1, 0.5, 0.8, 1.0]),
        np.array([33, 35, 30, 31, 25]),
        np.array([60] * 5),
    )
    assert abs(sens.decline_p_value(data) - 0.0606) < 5e-4
    everywhere = sens.SensitivityData(
        "mass", np.array([0.0, 0.5, 1.0]), np.array([10, 10, 10]), np.array([10] * 3)
    )
    assert sens.decline_p_value(everywhere) == 1.0


def test_flat_noisy_curve_is_saturated_even_where_the_fit_crosses():
    # The measured Striking static-friction counts: flat within the noise, yet a fit crosses
    # 0.9 x max inside the range; the decline test (p = 0.06) must mark it saturated.
    levels = np.array([0.0, 0.1, 0.2, 0.3, 0.45, 0.6, 0.8, 1.0])
    flat = sens.SensitivityData(
        "static_friction", levels, np.array([33, 35, 30, 26, 30, 28, 31, 25]), np.array([60] * 8)
    )
    fit = sens.select_best_fit(flat.levels, flat.success_rate, flat.trials)
    assert not sens.threshold(fit).saturated  # the fit alone would give a threshold
    steep = sens.SensitivityData(
        "dynamic_friction", levels, np.array([34, 25, 18, 30, 25, 28, 12, 5]), np.array([60] * 8)
    )
    with pytest.warns(UserWarning, match="static_friction: no significant decline"):
        result = sens.sensitivity_thresholds([flat, steep])
    assert result["static_friction"].saturated and result["static_friction"].threshold == 2.0
    assert result["static_friction"].decline_p > 0.05
    assert not result["dynamic_friction"].saturated and result["dynamic_friction"].decline_p < 1e-6
    assert 0.1 < result["dynamic_friction"].threshold < 1.0
