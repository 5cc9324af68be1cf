"""Error measures Eq. (18)-(20) against hand-computed cases."""
import numpy as np
import pytest

from washlab.components.fitting.measures import (energy_error, energy_errors, force_error,
                                               loop_area, mean_force_error)
from washlab.components.errors import ModelInputError

T = np.linspace(0, 2 * np.pi, 1000, endpoint=False)
F = 30.0 * np.sin(T)                      # RMS about the mean: 30 / sqrt(2)


def test_force_error_of_an_offset_model():
    # RMS(model - exp) = 3, spread = 30 / sqrt(2): E_j = 3 sqrt(2) / 30
    assert force_error(F + 3.0, F) == pytest.approx(3.0 * np.sqrt(2) / 30.0, rel=1e-12)


def test_force_error_of_a_scaled_model_and_of_a_mean_shift_in_the_data():
    assert force_error(1.2 * F, F) == pytest.approx(0.2, rel=1e-12)
    # the normalisation removes the measured mean: adding 100 N to both changes nothing
    assert force_error(1.2 * F + 100, F + 100) == pytest.approx(0.2, rel=1e-12)
    assert force_error(F, F) == 0.0


def test_mean_force_error_is_the_mean():
    assert mean_force_error([0.1, 0.2, 0.6]) == pytest.approx(0.3)
    with pytest.raises(ModelInputError):
        mean_force_error([])


def test_loop_area_of_an_ellipse_either_direction():
    a, b = 0.01, 30.0
    z, f = a * np.cos(T), b * np.sin(T)
    assert loop_area(z, f) == pytest.approx(np.pi * a * b, rel=1e-5)
    assert loop_area(z[::-1], f[::-1]) == pytest.approx(np.pi * a * b, rel=1e-5)
    # a line (spring) encloses nothing
    assert loop_area(z, 1000 * z) == pytest.approx(0.0, abs=1e-12)


def test_energy_error_of_a_model_with_a_known_area():
    z = 0.01 * np.cos(T)
    measured = 30.0 * np.sin(T) + 2000 * z          # spring slope adds no area
    model = 24.0 * np.sin(T) + 2500 * z             # 80 % of the measured area
    assert energy_errors([z], [model], [measured])[0] == pytest.approx(0.2, rel=1e-6)
    model2 = 36.0 * np.sin(T)                        # 120 %
    assert energy_error([z, z], [model, model2], [measured, measured]) == pytest.approx(0.2, rel=1e-6)


def test_energy_error_skips_loops_without_area():
    z = 0.01 * np.cos(T)
    errs = energy_errors([z], [np.sin(T)], [100 * z])
    assert np.isnan(errs[0])


def test_bad_input_is_refused():
    with pytest.raises(ModelInputError):
        force_error(F[:10], F)
    with pytest.raises(ModelInputError, match="constant"):
        force_error(F, np.ones_like(F))
