import dataclasses
import tomllib

import pytest

from drive_irl.config import (
    Config,
    configs_dir,
    configuration_reference,
    load_config,
    load_driver_style,
    load_weights,
)
from drive_irl.errors import ConfigError
from drive_irl.layout import FEATURE_NAMES, K

from .conftest import ROOT


def test_feature_names_one_source():
    from drive_irl.layout import FEATURE_SETS

    assert len(set(FEATURE_NAMES)) == K and FEATURE_SETS["base"] == FEATURE_NAMES[:12]
    assert set(FEATURE_SETS["base"]) < set(FEATURE_SETS["style"]) < set(FEATURE_SETS["traffic"]) == set(FEATURE_NAMES)


def test_weights_files_choose_their_feature_set(tmp_path):
    """A file listing the paper's 12 is a base reward, one listing the style set a style reward; each writes
    back alike, a larger random reward extends the smaller one of the same seed, and the expert (traffic set)
    restricted to the base set keeps its base weights."""
    from drive_irl.config import Weights, random_weights

    expert = load_weights(configs_dir() / "weights" / "expert.toml")
    assert expert.feature_set == "traffic" and len(expert.to_toml().splitlines()) == 24
    base = expert.restricted_to("base")
    assert base.theta[:12] == expert.theta[:12] and max(base.theta[12:]) == 0
    (tmp_path / "b.toml").write_text(base.to_toml())
    assert load_weights(tmp_path / "b.toml").feature_set == "base"
    style = base.in_set("style")
    p = tmp_path / "s.toml"
    p.write_text(style.to_toml())
    back = load_weights(p)
    assert back.feature_set == "style" and back.theta == base.theta
    r0, r1, r2 = random_weights(4), random_weights(4, "style"), random_weights(4, "traffic")
    assert r1.theta[:12] == r0.theta[:12] and min(r1.theta[12:19]) > 0 and max(r0.theta[12:]) == 0
    assert r2.theta[:19] == r1.theta[:19] and min(r2.theta[19:]) > 0
    with pytest.raises(ValueError, match="outside the base set"):
        r1.in_set("base")
    assert isinstance(r2.restricted_to("style"), Weights)


def test_shipped_planner_toml_equals_defaults():
    assert load_config(configs_dir() / "planner.toml") == Config()


def test_configuration_docs_are_current():
    assert (ROOT / "docs" / "configuration.md").read_text() == configuration_reference()


def test_shipped_weights_and_styles_load():
    w = load_weights(configs_dir() / "weights" / "expert.toml")
    assert len(w.theta) == K and min(w.theta) >= 0
    for p in (configs_dir() / "drivers").glob("*.toml"):
        assert load_driver_style(p).name == p.stem


def write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[planner]\nbudgett = 5\n", "unknown key(s) budgett"),
        ("[planner]\nbudget = 'many'\n", "expected an integer"),
        ("[planner]\nbudget = 0\n", "out of range"),
        ("[planner]\ntransition_s = nan\n", "must be finite"),
        ("[planer]\n", "unknown section"),
        ("[planner\n", "malformed TOML"),
        ("[vehicle]\naccel_max_mps2 = 9.0\nfriction_accel_mps2 = 5.0\n", "impossible limits"),
    ],
)
def test_config_errors_name_file_key_and_rule(tmp_path, text, needle):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert needle in str(e.value) and str(p) in str(e.value)


def test_missing_file():
    with pytest.raises(ConfigError, match="file not found"):
        load_config("/nonexistent/planner.toml")


def full_weights(**over):
    vals = {n: 1.0 for n in FEATURE_NAMES}
    vals.update(over)
    return "[weights]\n" + "\n".join(f"{k} = {v}" for k, v in vals.items()) + "\n"


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[weights]\nvelocity_deviation = 1.0\n", "missing weight(s)"),
        (full_weights() + "speed = 1.0\n", "unknown feature(s) speed"),
        (full_weights(curb="nan"), "finite number"),
        (full_weights(curb=-1.0), "must be >= 0"),
        ("[weigths]\n", "unknown section"),
    ],
)
def test_weights_errors(tmp_path, text, needle):
    with pytest.raises(ConfigError) as e:
        load_weights(write(tmp_path, text))
    assert needle in str(e.value)


def test_weights_roundtrip(tmp_path):
    from drive_irl.config import Weights

    w = Weights.from_array([0.1 * i for i in range(K)], scales=[1.0 + i for i in range(K)], name="x")
    p = write(tmp_path, w.to_toml())
    back = load_weights(p)
    assert back.theta == w.theta and back.scales == w.scales
    assert tomllib.loads(w.to_toml())["weights"]["curb"] == pytest.approx(0.8)


def test_configs_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        Config().planner.budget = 3  # type: ignore[misc]


def test_feature_docs_are_current():
    from drive_irl.layout import feature_table

    assert feature_table() in (ROOT / "docs" / "features.md").read_text()


def test_shipped_feature_set_configs_choose_their_sets():
    assert Config().features.set == "traffic"
    cpu, gpu = (load_config(configs_dir() / f"paper_features{s}.toml") for s in ("_cpu", ""))
    assert cpu.features.set == gpu.features.set == "base"
    assert cpu.planner == load_config(configs_dir() / "demo.toml").planner and gpu.planner == Config().planner
    cpu, gpu = (load_config(configs_dir() / f"style_features{s}.toml") for s in ("_cpu", ""))
    assert cpu.features.set == gpu.features.set == "style"
    assert cpu.planner == load_config(configs_dir() / "demo.toml").planner and gpu.planner == Config().planner
