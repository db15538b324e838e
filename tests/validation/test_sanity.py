"""Physical sanity step tests (Carlsson 2006, Figures 6.4-6.8)."""

import pytest

from hstid.estimators.polynomial import PolynomialModel
from hstid.validation.sanity import check_signs, step_sign


def _pump_speed_model(dp_gain):
    # omega_p from (Dp, dp): a step in either should slow the pump (gain < 0).
    return PolynomialModel([1, -0.9], [[dp_gain], [-0.02]], [1, 1])


def test_step_sign_reports_initial_and_settled_change():
    model = PolynomialModel([1, -0.9], [[0.5], [2.0]], [1, 1])
    chk = step_sign(model, [1.0, 3.0], 1, 0.5, n_settle=200, n_after=300)
    # Static gain 2 / 0.1 = 20 per unit: settled change 10, first change 2 * 0.5 = 1.
    assert chk.settled_change == pytest.approx(10.0, rel=1e-6)
    assert chk.initial_change == pytest.approx(1.0, rel=1e-9)
    assert chk.settled_sign == 1 and chk.initial_sign == 1 and not chk.inverse_response
    assert chk.response.shape == (300,) and chk.passed is None
    assert chk.to_dict()["settled_change"] == chk.settled_change


def test_check_signs_passes_physical_and_flags_wrong_sign_model():
    good = check_signs(_pump_speed_model(-0.5), [80.0, 200.0], {0: -1, 1: -1})
    assert [c.passed for c in good] == [True, True]
    # The thesis's Figure 6.5 failure: the pump speeds *up* for a larger displacement.
    wrong = check_signs(_pump_speed_model(+0.5), [80.0, 200.0], {0: -1, 1: -1})
    assert [c.passed for c in wrong] == [False, True]
    assert wrong[0].settled_sign == 1 and wrong[0].step == pytest.approx(8.0)


def test_negative_step_judges_gain_not_change():
    model = _pump_speed_model(-0.5)
    chk = step_sign(model, [80.0, 200.0], 0, -5.0, expected=-1, n_settle=100, n_after=200)
    assert chk.settled_change > 0 and chk.settled_sign == -1 and chk.passed


def test_inverse_response_detected():
    model = PolynomialModel([1, -0.8], [[-1.0, 3.0]], [1])  # non-minimum-phase zero
    chk = step_sign(model, [0.0], 0, 1.0, n_settle=50, n_after=200, expected=1)
    assert chk.inverse_response and chk.initial_sign == -1 and chk.passed


def test_step_sign_rejects_bad_arguments():
    model = _pump_speed_model(-0.5)
    with pytest.raises(ValueError, match="input_index"):
        step_sign(model, [1.0, 1.0], 2, 1.0)
    with pytest.raises(ValueError, match="non-zero"):
        step_sign(model, [1.0, 1.0], 0, 0.0)
    with pytest.raises(ValueError, match="expected"):
        step_sign(model, [1.0, 1.0], 0, 1.0, expected=2)
    with pytest.raises(ValueError, match="not finite"):
        step_sign(
            PolynomialModel([1, -1.5], [[1.0]], [1]), [1.0], 0, 1.0, n_settle=5000, n_after=5000
        )
