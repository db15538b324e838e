"""Maps, efficiency lookup and the parameter vector (thesis §6.1.1, §6.1.4, Appendix C.3)."""

import numpy as np
import pytest

from hstid.config import default_config
from hstid.configure import hst_params_from_config, motor_map_from_config, pump_map_from_config
from hstid.physics import bilinear, pump_map_code, pump_map_text
from hstid.units import cm3_per_rev_to_m3_per_rad, rpm_to_rad_s

CM3 = float(cm3_per_rev_to_m3_per_rad(1.0))


def test_pump_map_code_matches_thesis_formula_and_clamps():
    d = pump_map_code([0.2, 0.307, 0.63, 0.857, 1.2], -82 * CM3, 147 * CM3, 0.550, 147 * CM3) / CM3
    # Appendix C.3: max(0, -82 + i*147/0.55); zero at ~307 mA, 147 at ~857 mA, clamped above.
    assert d[0] == 0.0
    assert d[1] == pytest.approx(0.0, abs=0.1)
    assert d[2] == pytest.approx(-82 + 0.63 * 147 / 0.55)  # ≈ 86 cm³/rev (brief's flow check)
    assert d[3] == pytest.approx(147.0, abs=0.2)
    assert d[4] == 147.0


def test_pump_map_text_is_zero_below_300ma_and_full_at_800ma():
    d = pump_map_text([0.25, 0.30, 0.55, 0.80, 0.9], 0.3, 0.8, 147 * CM3) / CM3
    np.testing.assert_allclose(d, [0, 0, 73.5, 147, 147])


def test_config_maps_follow_the_thesis_tables():
    cfg = default_config()
    dm = motor_map_from_config(cfg)(np.array([0.2, 0.33, 0.43, 0.56, 0.9])) / CM3
    np.testing.assert_allclose(dm, [160, 160, 100, 68, 68])
    assert pump_map_from_config(cfg)(0.63) / CM3 == pytest.approx(86.38, abs=0.01)


def test_bilinear_hits_table_points_and_clamps_outside():
    cfg = default_config()
    t = cfg.efficiency.volumetric_pump
    xa, ya = np.array(t.displacement_cm3_per_rev), np.array(t.speed_rpm)
    v = np.array(t.values)
    assert bilinear(xa, ya, v, 85.0, 1350.0) == pytest.approx(0.86)
    assert bilinear(xa, ya, v, 500.0, 9000.0) == pytest.approx(0.93)  # clamped to the corner
    assert bilinear(xa, ya, v, -5.0, -1.0) == pytest.approx(0.56)
    mid = bilinear(xa, ya, v, (85 + 147) / 2, (1100 + 1350) / 2)
    assert mid == pytest.approx(np.mean([0.84, 0.86, 0.90, 0.92]))


def test_params_from_config_are_si_and_vector_round_trips():
    cfg = default_config()
    p = hst_params_from_config(cfg)
    assert p.J_pd == pytest.approx(0.0023 + 0.17)
    assert p.V == pytest.approx(1.22 * np.pi * 0.0125**2)
    assert p.p_relief == pytest.approx(415e5)
    assert p.vp_speed[2] == pytest.approx(float(rpm_to_rad_s(1350)))
    vec = p.to_vector()
    assert len(vec) == len(p.names()) == len(p.units()) == 15 + 15 + 15
    assert p.from_vector(vec) == p
    q = p.from_vector(vec * 1.01)
    assert q.mu_p == pytest.approx(10.1) and q.eta_vm[1, 2] == pytest.approx(0.91 * 1.01)
    lo, hi = p.bounds()
    assert np.all(lo <= vec) and np.all(vec <= hi)
    p.check()
    with pytest.raises(ValueError, match="eta_tp"):
        p.replace(eta_tp=1.5).check()
    with pytest.raises(ValueError, match="elements"):
        p.from_vector(vec[:-1])
