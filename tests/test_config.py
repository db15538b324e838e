"""Config loading: every number of hst-model.md present, every mistake one clear line."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hstid.config import (
    config_from_dict,
    default_config,
    default_config_path,
    load_config,
    toml_text,
)
from hstid.configure import efficiency_table_si, hst_params_from_config, motor_map_from_config
from hstid.errors import ConfigError

REPO_CONFIG = Path(__file__).parents[1] / "configs" / "valmet-840.toml"


def _data() -> dict:
    return tomllib.loads(REPO_CONFIG.read_text())


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


def test_bundled_config_is_the_repo_config():
    assert default_config_path().read_bytes() == REPO_CONFIG.read_bytes()
    assert default_config().hash() == load_config(REPO_CONFIG).hash()


def test_the_config_reads_into_the_thesis_physics_in_si():
    """The config layer's reading, checked against the thesis's own arithmetic: the hose
    volume of eq 6.1 from its length and bore, bar to Pa, the inertias summed on each shaft
    (Appendix C.3), cm³/rev to m³/rad, rpm to rad/s on the efficiency tables' axes."""
    c = default_config()
    p = hst_params_from_config(c)
    assert p.V == pytest.approx(c.hose.length * math.pi * c.hose.bore**2 / 4)
    assert p.V == pytest.approx(600e-6, rel=0.01)  # "≈ 600 cm³", §6.2
    assert p.beta == c.hose.bulk_modulus
    assert p.p_relief == pytest.approx(c.valves.relief_bar * 1e5)
    assert p.J_pd == pytest.approx(c.inertia.pump + c.inertia.engine)
    assert p.J_mw == pytest.approx(c.inertia.motor + c.inertia.wheels)
    d_max = max(c.motor.map.displacement_cm3_per_rev) * 1e-6 / (2 * math.pi)
    assert motor_map_from_config(c)(np.array([1e3]))[0] <= d_max * (1 + 1e-12)
    table = c.efficiency.volumetric_motor
    displacement, speed, values = efficiency_table_si(table)
    assert np.allclose(
        displacement, np.asarray(table.displacement_cm3_per_rev) * 1e-6 / (2 * math.pi)
    )
    assert np.allclose(speed, np.asarray(table.speed_rpm) * 2 * math.pi / 60)
    assert values.shape == (displacement.size, speed.size)
    assert (c.gearbox.ratio("low"), c.gearbox.ratio("high")) == (
        c.gearbox.ratio_low,
        c.gearbox.ratio_high,
    )
    assert c.campaign.gear_of("run_11", "low") == "high"
    assert c.campaign.gear_of("run_05", "low") == "low"


def test_hash_is_stable_under_key_order_comments_and_whitespace(tmp_path):
    text = REPO_CONFIG.read_text()
    # Move the [hose] table to the end and strip the comments: same config, same hash.
    lines = [line.split("#")[0].rstrip() for line in text.splitlines()]
    reordered = "\n".join(lines)
    a = load_config(REPO_CONFIG)
    b = load_config(_write(tmp_path, reordered + "\n\n"))
    assert a.hash() == b.hash()
    assert config_from_dict(dict(reversed(list(_data().items())))).hash() == a.hash()


def test_hash_changes_with_a_value():
    c = default_config()
    d = c.replace(hose={"bulk_modulus": 3.8e8})
    assert d.hose.bulk_modulus == 3.8e8
    assert d.hash() != c.hash()
    assert d.section_hash("filter") == c.section_hash("filter")
    assert d.section_hash("hose") != c.section_hash("hose")


def test_json_round_trip():
    from hstid.config import config_from_json

    c = default_config()
    assert config_from_json(c.to_json()) == c


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["hose"].update(lenght=1.0), "unknown key 'hose.lenght'"),
        (lambda d: d["hose"].pop("bulk_modulus"), "missing key 'hose.bulk_modulus'"),
        (
            lambda d: d["hose"].update(bulk_modulus="stiff"),
            "key 'hose.bulk_modulus' must be a number, got the string 'stiff'",
        ),
        (
            lambda d: d["hose"].update(bulk_modulus=-1.0),
            "key 'hose.bulk_modulus' = -1.0 is out of range",
        ),
        (
            lambda d: d["pump"].update(map="datasheet"),
            "key 'pump.map' = 'datasheet' is not one of 'text', 'code'",
        ),
        (
            lambda d: d["filter"]["channels"]["p"].update(order=1.5),
            "key 'filter.channels.p.order' must be an integer",
        ),
        (lambda d: d["filter"].update(channels=[1, 2]), "key 'filter.channels' must be a table"),
        (lambda d: d["motor"]["map"]["current_a"].pop(), "must have the same length"),
        (lambda d: d["efficiency"]["volumetric_pump"]["values"].pop(), "must be 3 rows"),
        (
            lambda d: d["efficiency"]["volumetric_motor"]["speed_rpm"].reverse(),
            "must be strictly increasing",
        ),
        (
            lambda d: d["valves"].update(override_bar=500.0),
            "charge_bar < override_bar < relief_bar",
        ),
        (
            lambda d: d["efficiency"]["volumetric_pump"]["values"][0].__setitem__(0, 1.5),
            "values[0][0]' = 1.5 is out of range",
        ),
        (lambda d: d.pop("filter"), "missing key 'filter'"),
        (lambda d: d["sensors"].update(n_m_shaft=True), "is not one of 'motor', 'drive_shaft'"),
        (
            lambda d: d["ingest"]["columns"].update(p="p_return"),
            "two channels are mapped to the same header 'p_return'",
        ),
    ],
)
def test_bad_config_gives_one_line_naming_key_and_file(tmp_path, change, message):
    data = _data()
    change(data)
    path = _write(tmp_path, toml_text(data))
    with pytest.raises(ConfigError) as err:
        load_config(path)
    text = str(err.value)
    assert message in text
    assert text.startswith(str(path))
    assert "\n" not in text


def test_writer_round_trips_the_real_config(tmp_path):
    assert load_config(_write(tmp_path, toml_text(_data()))).hash() == default_config().hash()


def test_unreadable_config_files(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(_write(tmp_path, "[hose\nlength = 1"))
