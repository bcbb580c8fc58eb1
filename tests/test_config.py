"""Config loading and validation: every bad key, type or range is a named ConfigError."""

from __future__ import annotations

import math

import pytest

from taichi_dem import config
from taichi_dem.engine import model
from taichi_dem.config import Config, ConfigError


def _write(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults_are_the_paper_tables():
    cfg = Config()
    p = cfg.physics
    assert (p.radius, p.hamaker, p.charge_density, p.debye_length, p.min_separation) == (
        5.0e-9, 2.0e-20, 0.01, 0.304e-9, 0.5e-9)
    assert (p.kn, p.ks, p.cn, p.cs, p.density) == (0.1, 0.1, 1.0e-8, 1.0e-8, 1500.0)
    assert cfg.system.n == 9000


def test_toml_round_trip(tmp_path):
    cfg = Config().replace(physics={"friction": 10.0}, system={"n": 50},
                           loading={"P_star": [0.1, 0.2]})
    back = config.load(_write(tmp_path, cfg.to_toml()))
    assert back == cfg
    assert back.physics.friction == 10.0 and back.loading.P_star == (0.1, 0.2)


def test_int_accepted_for_float_key(tmp_path):
    cfg = config.load(_write(tmp_path, "[physics]\nfriction = 10\n"))
    assert cfg.physics.friction == 10.0 and isinstance(cfg.physics.friction, float)


@pytest.mark.parametrize("text, words", [
    ("[physiks]\nradius = 1e-9\n", ["unknown section", "physiks"]),
    ("[physics]\nradiuss = 1e-9\n", ["unknown key", "radiuss"]),
    ("[physics]\nradius = \"big\"\n", ["radius", "'big'", "number"]),
    ("[physics]\ndlvo = 1\n", ["dlvo", "1", "true or false"]),
    ("[system]\nn = 2.5\n", ["n", "2.5", "integer"]),
    ("[physics]\nradius = 0.0\n", ["radius", "0.0", "> 0"]),
    ("[physics]\nradius = -1e-9\n", ["radius", "-1e-09", "> 0"]),
    ("[physics]\nfriction = -0.5\n", ["friction", "-0.5", ">= 0"]),
    ("[physics]\nkn = -0.1\n", ["kn", "-0.1", ">= 0"]),
    ("[physics]\nks = -1.0\n", ["ks", "-1.0", ">= 0"]),
    ("[physics]\ncn = -1e-8\n", ["cn", "-1e-08", ">= 0"]),
    ("[system]\nn = 1\n", ["n", "1", ">= 2"]),
    ("[numerics]\nprecision = \"f16\"\n", ["precision", "'f16'", "allowed"]),
    ("[physics]\nmin_separation_rule = \"clamp\"\n", ["min_separation_rule", "'clamp'", "'shift', 'cap'"]),
    ("[physics]\nfriction_bound = \"total\"\n", ["friction_bound", "'total'", "'contact', 'net'"]),
    ("[numerics]\ndt_safety = 1.5\n", ["dt_safety", "1.5", "<= 1"]),
    ("[system]\npacking_fraction = 0.95\n", ["packing_fraction", "0.95"]),
    ("[loading]\nP_star = [0.1, -0.2]\n", ["P_star", "-0.2", "> 0"]),
    ("[loading]\nP_star = [0.1, true]\n", ["P_star", "True"]),
    ("[physics]\nradius = nan\n", ["radius", "nan", "finite"]),
    ("physics = 3\n", ["physics", "table"]),
])
def test_bad_config_file_names_key_and_value(tmp_path, text, words):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        config.load(path)
    msg = str(exc.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, (w, msg)


def test_bad_toml_syntax(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(_write(tmp_path, "[physics\nradius = 1\n"))


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        config.load(tmp_path / "nope.toml")


def test_from_dict_and_replace_errors():
    with pytest.raises(ConfigError, match=r"unknown section \[bogus\]"):
        config.from_dict({"bogus": {}})
    with pytest.raises(ConfigError, match=r"unknown section \[bogus\]"):
        Config().replace(bogus={"x": 1})
    with pytest.raises(ConfigError, match=r"unknown key \[physics\] mu"):
        Config().replace(physics={"mu": 0.5})
    with pytest.raises(ConfigError, match=r"friction = -1"):
        Config().replace(physics={"friction": -1})
    with pytest.raises(ConfigError, match="at least one load step"):
        Config().replace(loading={"P_star": []})


def test_dt_above_stability_limit_is_refused():
    limit = model.stability_limit(Config())
    ok = model.build_model(Config().replace(numerics={"dt": 0.99 * limit}))
    assert ok.dt == 0.99 * limit and ok.dt_limit == limit
    with pytest.raises(ConfigError) as exc:
        model.build_model(Config().replace(numerics={"dt": 1.01 * limit}))
    msg = str(exc.value)
    assert "dt" in msg and "stability limit" in msg and f"{limit:.4g}" in msg
    assert f"{1.01 * limit:.4g}" in msg


def test_automatic_dt_and_stability_limit_values():
    cfg = Config()
    m = model.build_model(cfg)
    assert m.dt == pytest.approx(cfg.numerics.dt_safety * m.dt_limit, rel=1e-15)
    # normal mode of the paper's disc (physics notes section 3): m_eff = m/2, zeta = 0.065
    mass = 1500 * math.pi * (5e-9) ** 2
    assert m.mass == pytest.approx(mass, rel=1e-14)
    m_eff = mass / 2
    zeta = 1e-8 / (2 * math.sqrt(m_eff * 0.1))
    assert zeta == pytest.approx(0.065, abs=1e-3)
    normal = 2 / math.sqrt(0.1 / m_eff) * (math.sqrt(1 + zeta**2) - zeta)
    assert m.dt_limit <= normal
    # rolling tangential mode is stiffer: effective mass m / (2 (1 + m R^2 / I)) = m / 6
    tang = model.damped_limit(0.1, 1e-8, mass / 6)
    assert m.dt_limit == pytest.approx(min(normal, tang), rel=1e-14)
    off = model.build_model(cfg.replace(physics={"tangential": False}))
    assert off.dt_limit == pytest.approx(normal, rel=1e-14)


def test_no_time_scale_is_refused():
    with pytest.raises(ConfigError, match="kn = ks = 0"):
        model.build_model(Config().replace(physics={"kn": 0.0, "ks": 0.0, "cn": 0.0, "cs": 0.0}))


def test_dlvo_without_cutoff_is_refused():
    with pytest.raises(ConfigError, match="dlvo_cutoff"):
        model.build_model(Config().replace(physics={"dlvo_cutoff": 0.0}))


def test_dlvo_without_min_separation_is_refused():
    with pytest.raises(ConfigError, match="min_separation = 0 with dlvo = true"):
        model.build_model(Config().replace(physics={"min_separation": 0.0}))
    assert model.build_model(Config().replace(physics={"min_separation": 0.0, "dlvo": False})).pull_off == 0


def test_modelling_options_default_and_reach_the_model():
    c = Config()
    assert (c.physics.min_separation_rule, c.physics.friction_bound) == ("shift", "contact")
    m = model.build_model(c.replace(physics={"min_separation_rule": "cap", "friction_bound": "net"}))
    assert (m.min_separation_rule, m.friction_bound) == ("cap", "net")
    assert m.dlvo_table_start == m.a_c and model.build_model(c).dlvo_table_start == 0.0


def test_model_derived_numbers():
    m = model.build_model(Config())
    # physics notes section 2: F0 = 3.31e-11 N, delta0 = 3.31e-10 m = 0.066 R
    assert m.pull_off == pytest.approx(3.31e-11, rel=5e-3)
    assert m.delta0 == pytest.approx(m.pull_off / 0.1, rel=1e-15)
    assert m.delta0 / m.radius == pytest.approx(0.066, abs=1e-3)
    assert m.r_cut == pytest.approx(2 * m.radius + 5e-9)
    assert m.r_list == pytest.approx(m.r_cut + 0.2 * m.radius)
    assert m.adhesion_energy > 0
    no = model.build_model(Config().replace(physics={"dlvo": False}))
    assert no.pull_off == 0 and no.h_cut == 0 and no.r_cut == pytest.approx(2 * no.radius)
