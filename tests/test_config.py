"""The configuration: shipped defaults, overrides, and clear rejection of bad values."""

from __future__ import annotations

from pathlib import Path

import pytest

from dyrac.harness.rig import SimRig
from dyrac.harness.config import ConfigError, load_config


def test_defaults_hold_the_papers_numbers(cfg):
    assert cfg["controller"]["cm_kp"] == 0.8 and cfg["controller"]["cm_ki"] == 10.0
    assert (cfg["impedance"]["k_high"], cfg["impedance"]["b_high"]) == (100.0, 0.8)
    assert (cfg["impedance"]["k_low"], cfg["impedance"]["b_low"]) == (10.0, 0.01)
    assert cfg["actuator"]["inertia"] == 0.0125
    assert cfg["actuator"]["wall_stiffness"] == 10000.0


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


def test_file_overrides_merge_key_by_key(tmp_path):
    cfg = load_config(write(tmp_path, "[controller]\ncm_kp = 0.5\n[operator.step]\namplitude = 0.2\n"))
    assert cfg["controller"]["cm_kp"] == 0.5
    assert cfg["controller"]["cm_ki"] == 10.0
    assert cfg["operator"]["step"]["amplitude"] == 0.2
    assert cfg["operator"]["step"]["rise_time"] == 0.05


@pytest.mark.parametrize("text,message", [
    ("[controller]\ncm_kp = -1\n", "controller.cm_kp: must be >= 0"),
    ("[impedance]\nk_min = 0\n", "impedance.k_min: must be > 0"),
    ("[impedance]\nk_min = 200\n", "impedance.k_min: must be less than impedance.k_max"),
    ("[impedance]\nmode = 'Z'\n", "impedance.mode: must be one of H, L, A"),
    ("[controller]\ncm_gain = 1\n", "controller.cm_gain: unknown key"),
    ("[nonsense]\nx = 1\n", "nonsense: unknown table"),
    ("[bus]\nfd = 'yes'\n", "bus.fd: must be true or false"),
    ("[actuator]\ncontact_substeps = 2.5\n", "actuator.contact_substeps: must be an integer"),
    ("[controller]\ncm_ki = inf\n", "controller.cm_ki: must be finite"),
    ("[controller\n", "not valid TOML"),
])
def test_bad_values_are_rejected_with_the_key(tmp_path, text, message):
    with pytest.raises(ConfigError) as info:
        load_config(write(tmp_path, text))
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_values_the_frames_cannot_carry_are_rejected(tmp_path):
    cfg = load_config(write(tmp_path, "[impedance]\nk_high = 500\nk_max = 600\n"))
    with pytest.raises(ConfigError, match=r"impedance.k_high: 500 is outside STIFF_CMD.KSet's range"):
        SimRig(cfg)


def test_missing_file():
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config("/nonexistent.toml")
