"""Config loading: defaults, quick/tiny overrides, clear errors, root resolution."""

from pathlib import Path

import pytest

from torchmotion.evaluation.config import ConfigError, load_config, resolve_root

REPO = Path(__file__).resolve().parents[2]


def test_shipped_configs_load_in_every_mode():
    for name in ("paper", "opencap", "cmu"):
        for mode in (None, "quick", "tiny"):
            cfg = load_config(REPO / "configs" / f"{name}.yaml", mode=mode)
            assert cfg["labels"] and cfg["_mode"] == mode


def test_quick_overrides_apply(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("evaluation: {folds: 8}\nquick: {evaluation: {folds: 2}}\ntiny: {evaluation: {max_recordings: 1}}\n")
    assert load_config(p)["evaluation"]["folds"] == 8
    assert load_config(p, mode="quick")["evaluation"]["folds"] == 2
    tiny = load_config(p, mode="tiny")["evaluation"]
    assert tiny["folds"] == 2 and tiny["max_recordings"] == 1


def test_unknown_keys_and_bad_values_name_the_file_and_key(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("evaluation: {levelz: [0.2]}\n")
    with pytest.raises(ConfigError, match=r"bad.yaml.*levelz"):
        load_config(p)
    p.write_text("evaluation: {levels: [0.2, 1.5]}\n")
    with pytest.raises(ConfigError, match="levels"):
        load_config(p)
    p.write_text("models: {gp: {}}\n")
    with pytest.raises(ConfigError, match="ppca, promp"):
        load_config(p)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")


def test_root_resolution_relative_to_config_and_env(tmp_path, monkeypatch):
    (tmp_path / "data" / "set").mkdir(parents=True)
    p = tmp_path / "c.yaml"
    p.write_text("dataset: {name: x, root: data/set}\n")
    assert resolve_root(load_config(p)) == (tmp_path / "data" / "set").resolve()
    p.write_text("dataset: {name: x, folder: set}\n")
    monkeypatch.setenv("TORCHMOTION_DATA", str(tmp_path / "data"))
    assert resolve_root(load_config(p)) == (tmp_path / "data" / "set").resolve()
    assert resolve_root(load_config(None)) is None
