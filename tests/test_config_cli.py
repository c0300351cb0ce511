"""``simppi-config show``: the configuration as TOML that loads back to the same configuration, per table, and its
refusals (one line, exit 2)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import tomllib

import pytest

from shared.config import load_config
from shared.config_cli import config_toml
from shared.errors import ConfigError
from tests.test_e2e import ROOT, env

FILE = """
[mppi]
samples = 64
sigma = [1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0]

[cost.tracking]
w_ori = 20.0
"""


def field_paths(obj, prefix: str = "") -> set[str]:
    """Every leaf field of a configuration, dotted."""
    out: set[str] = set()
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        name = f"{prefix}{f.name}"
        out |= field_paths(value, f"{name}.") if dataclasses.is_dataclass(value) else {name}
    return out


def toml_paths(table: dict, prefix: str = "") -> set[str]:
    out: set[str] = set()
    for key, value in table.items():
        out |= toml_paths(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}"}
    return out


@pytest.mark.parametrize("file, sets, samples", [
    (None, [], 128),
    (None, ['model.robot="ur5"'], 128),
    (FILE, [], 64),
    (FILE, ["mppi.samples=256", 'law.form="integrated_reference"', "law.kv=500.0", 'server.endpoint="ipc:///tmp/x"'],
     256),
])
def test_shown_configuration_loads_back_equal_with_every_field(tmp_path, file, sets, samples):
    """The text has every leaf field of the configuration (so nothing falls back to a default on loading it), and
    loading it gives a configuration equal to the one shown: the defaults, the UR5's own, a file, a file plus
    overrides."""
    src = None
    if file is not None:
        src = tmp_path / "in.toml"
        src.write_text(file)
    cfg = load_config(src, sets)
    text = config_toml(cfg)
    assert toml_paths(tomllib.loads(text)) == field_paths(cfg)
    out = tmp_path / "shown.toml"
    out.write_text(text)
    assert load_config(out) == cfg and load_config(out).mppi.samples == samples
    if sets:
        assert load_config(out) != load_config(src)


def test_a_section_is_a_partial_file_of_that_table(tmp_path):
    """--section cost.tracking: only that table, nested under its own names, which loads as a partial file."""
    cfg = load_config(overrides=["cost.tracking.w_ori=20.0"])
    text = config_toml(cfg, "cost.tracking")
    table = tomllib.loads(text)
    assert list(table) == ["cost"] and list(table["cost"]) == ["tracking"]
    out = tmp_path / "part.toml"
    out.write_text(text)
    assert load_config(out).cost.tracking == cfg.cost.tracking and load_config(out).mppi == load_config().mppi


@pytest.mark.parametrize("section, valid", [("cost.trackin", "a known key of [cost]: did you mean cost.tracking?"),
                                            ("mppi.samples", "a table (mppi.samples is a value)"),
                                            ("mpi", "a known key: did you mean mppi?")])
def test_a_bad_section_names_what_would_be_valid(section, valid):
    with pytest.raises(ConfigError) as err:
        config_toml(load_config(), section)
    assert err.value.field == "--section" and err.value.valid == valid


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "shared.config_cli", *args], env=env(), cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_the_command_prints_the_effective_configuration(tmp_path):
    """simppi-config show --config FILE --set ...: exit 0, TOML on stdout equal to load_config's of the same."""
    src = tmp_path / "in.toml"
    src.write_text(FILE)
    got = run_cli("show", "--config", str(src), "--set", "mppi.samples=32")
    assert got.returncode == 0, got.stderr
    out = tmp_path / "shown.toml"
    out.write_text(got.stdout)
    assert load_config(out) == load_config(src, ["mppi.samples=32"])


def test_the_command_lists_the_presets_and_their_files(tmp_path):
    """simppi-config presets: one entry per shipped preset with its file; --path NAME prints the file, which
    ``show --config`` loads to the preset's configuration; an unknown name is refused in one line, exit 2."""
    from shared.config import preset, preset_names

    got = run_cli("presets")
    assert got.returncode == 0, got.stderr
    entries = [line.split() for line in got.stdout.splitlines() if not line.startswith(" ")]
    assert [e[0] for e in entries] == list(preset_names()) and len(preset_names()) == 3
    assert all(e[1].endswith(f"shared/presets/{e[0]}.toml") for e in entries)
    path = run_cli("presets", "--path", "paper")
    assert path.returncode == 0 and path.stdout.strip().endswith("shared/presets/paper.toml")
    shown = run_cli("show", "--config", path.stdout.strip())
    out = tmp_path / "paper.toml"
    out.write_text(shown.stdout)
    assert load_config(out) == load_config(overrides=preset("paper"))
    bad = run_cli("presets", "--path", "storm")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "storm_like" in bad.stderr


def test_the_command_refuses_a_misspelt_key_in_one_line():
    """A misspelt override: exit 2, one line naming the key and the nearest name, nothing on stdout."""
    got = run_cli("show", "--set", "mppi.sampels=32")
    assert got.returncode == 2 and got.stdout == ""
    assert got.stderr.strip().splitlines() == [
        "error: invalid mppi.sampels = 32: expected a known key of [mppi]: did you mean mppi.samples?"]
