"""VehicleParams: validation, defaults, derived inertia."""

import math

import numpy as np
import pytest

from vehicle_env.params import ALL_PARAM_NAMES, DEFAULT_PARAMS, PARAM_NAMES, VehicleParams


def test_defaults_are_paper_table_iii_actual():
    p = VehicleParams()
    assert (p.m, p.lf, p.lr, p.Cx, p.Cy, p.CA) == (1700.0, 1.5, 1.5, 150000.0, 50000.0, 0.5)
    assert p.J is None
    assert DEFAULT_PARAMS == p
    assert p.wheelbase == 3.0


def test_inertia_derived_and_given():
    p = VehicleParams(m=2000.0, lf=1.2, lr=1.8)
    assert p.inertia == pytest.approx(((1.2 + 1.8) / 2) ** 2 * 2000.0, rel=1e-15)
    assert p.as_dict()["J"] == p.inertia
    assert "J" not in p.as_dict(include_derived=False)
    q = VehicleParams(J=3000.0, m=2000.0)
    assert q.inertia == 3000.0
    assert q.as_dict(include_derived=False)["J"] == 3000.0
    # a given J does not follow changes of m
    assert q.replace(m=1000.0).inertia == 3000.0
    # a derived one does
    assert p.replace(m=1000.0).inertia == pytest.approx(2.25 * 1000.0)


@pytest.mark.parametrize("name", ALL_PARAM_NAMES)
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf"), -float("inf"), "heavy"])
def test_invalid_values_name_parameter_and_value(name, value):
    with pytest.raises(ValueError) as exc:
        VehicleParams(**{name: value})
    msg = str(exc.value)
    assert repr(name) in msg
    assert repr(value) in msg


def test_unknown_name_rejected_with_valid_names():
    with pytest.raises(ValueError, match="mass") as exc:
        VehicleParams.from_any({"mass": 1500.0})
    assert "'m'" in str(exc.value)


def test_from_any_fills_defaults_and_accepts_overrides():
    p = VehicleParams.from_any({"m": 1500})
    assert p.m == 1500.0 and p.Cy == 50000.0
    assert VehicleParams.from_any(None) == DEFAULT_PARAMS
    assert VehicleParams.from_any(p, Cy=40000.0).Cy == 40000.0
    assert VehicleParams.from_any(p) is p                       # no copy, no re-validation
    with pytest.raises(TypeError):
        VehicleParams.from_any([1, 2, 3])


def test_explicit_inertia_marks_the_derived_J():
    from vehicle_env.params import explicit_inertia

    assert math.isnan(explicit_inertia({"m": 1700.0, "lf": 1.5, "lr": 1.5, "J": 2.25 * 1700.0}))
    assert explicit_inertia({"m": 1700.0, "lf": 1.5, "lr": 1.5, "J": 3000.0}) == 3000.0
    rows = explicit_inertia({"m": np.array([1500.0, 1700.0]), "lf": 1.5, "lr": 1.5, "J": np.array([3375.0, 3000.0])})
    assert math.isnan(rows[0]) and rows[1] == 3000.0
    assert explicit_inertia({"m": 1700.0}) is None


def test_theta_order_and_immutability():
    p = VehicleParams(lf=1.1, lr=1.9, m=1600, Cx=1e5, Cy=4e4)
    np.testing.assert_array_equal(p.theta(), [1.1, 1.9, 1600, 1e5, 4e4, 0.5, np.nan])   # derived J: NaN
    assert PARAM_NAMES == ("lf", "lr", "m", "Cx", "Cy", "CA", "J")
    np.testing.assert_array_equal(p.theta(("m", "CA")), [1600, 0.5])
    np.testing.assert_array_equal(p.replace(J=3000.0).theta(("m", "J")), [1600, 3000.0])
    with pytest.raises(AttributeError):
        p.m = 1.0  # frozen
    assert math.isfinite(p.inertia)
