"""Configuration: defaults are valid, files and overrides apply, and every bad value names its field."""

from __future__ import annotations

import dataclasses

import pytest

from shared.config import (MOVED_KEYS, PAPER_SETTINGS, PLANAR_DEFAULTS, STORM_LIKE, Config, GoalIKConfig,
                           InformedConfig, KernelsConfig, MPPIConfig, load_config, parse_override, preset, preset_names,
                           preset_path)
from shared.config.presets import toml_value
from shared.errors import ConfigError


def test_defaults_follow_the_paper_where_it_gives_values():
    """N = 128, K = 64 = 54 + 10, dt1 = 1 ms, dt2 in the paper's 1-250 ms range, eB1 = 0.6, eB2 = 0.0125,
    gamma = 0.99; simppi's own choices on top (setting B, BENCHMARKS.md): the goal-time target with informed
    samples, lambda relative to the cost spread, dt2 <= 0.1 s, w_ori = 50."""
    cfg = load_config()
    assert (cfg.mppi.samples, cfg.mppi.steps, cfg.mppi.fine_steps, cfg.mppi.coarse_steps) == (128, 64, 54, 10)
    assert cfg.mppi.dt1_s == 0.001 and 0.001 <= cfg.horizon.dt2_max_s <= 0.25
    assert (cfg.horizon.e_b1, cfg.horizon.e_b2) == (0.6, 0.0125)
    assert cfg.mppi.discount == 0.99 and cfg.mppi.temperature == 1.0
    assert (cfg.mppi.goal_ik.mode, cfg.mppi.informed.mode, cfg.mppi.temperature_mode) == ("on", "on", "relative")
    assert (cfg.horizon.dt2_max_s, cfg.cost.tracking.w_ori) == (0.1, 50.0)


def test_paper_settings_restore_the_papers_method():
    """PAPER_SETTINGS: lambda = 1 fixed, purely random samples, dt2 up to 0.25 s, w_ori = 10, no guide."""
    cfg = load_config(overrides=PAPER_SETTINGS)
    assert (cfg.mppi.goal_ik.mode, cfg.mppi.informed.mode, cfg.mppi.temperature_mode) == ("off", "off", "fixed")
    assert (cfg.mppi.temperature, cfg.horizon.dt2_max_s, cfg.cost.tracking.w_ori) == (1.0, 0.25, 10.0)
    assert cfg.mppi.informed.guide_w == 0.0


@pytest.mark.parametrize("sets, field, other", [
    (["mppi.dt1_s=0.002"], "mppi.dt1_s", "robot.period_s = 0.001"),
    (["robot.period_s=0.002"], "mppi.dt1_s", "robot.period_s = 0.002"),
    (["mppi.ddq_max=12.0"], "mppi.ddq_max", "safety.ddq_max = 10.0"),
    (["safety.ddq_max=9.0"], "mppi.ddq_max", "safety.ddq_max = 9.0"),
])
def test_fields_that_mean_one_thing_are_checked_together(sets, field, other):
    """The solver's first step is the robot's tick (mppi.dt1_s = robot.period_s) and its u* clamp stays within the
    robot's (mppi.ddq_max <= safety.ddq_max): one without the other is refused in one line naming both; together
    they load."""
    with pytest.raises(ConfigError) as err:
        load_config(overrides=sets)
    assert err.value.field == field and other in err.value.valid and "\n" not in str(err.value)
    assert load_config(overrides=["mppi.dt1_s=0.002", "robot.period_s=0.002"]).mppi.dt1_s == 0.002
    assert load_config(overrides=["mppi.ddq_max=12.0", "safety.ddq_max=12.0"]).mppi.ddq_max == 12.0
    assert load_config(overrides=["mppi.ddq_max=5.0"]).mppi.ddq_max == 5.0  # a stricter planner


@pytest.mark.parametrize("name", ["paper", "storm_like", "planar"])
def test_a_preset_file_loads_as_its_overrides(name):
    """Each shipped preset (shared/presets/NAME.toml) loaded as a --config file gives the configuration its overrides
    give, and that configuration holds each value the file sets."""
    from_file = load_config(preset_path(name))
    assert from_file == load_config(overrides=preset(name))
    assert name in preset_names()
    flat = dataclasses.asdict(from_file)
    for text in preset(name):
        key, value = parse_override(text)
        *tables, leaf = key.split(".")
        got = flat
        for part in tables:
            got = got[part]
        assert got[leaf] == (tuple(value) if isinstance(value, list) else value), key


def test_the_named_presets_are_their_files():
    """PAPER_SETTINGS, STORM_LIKE and PLANAR_DEFAULTS are the presets' files; an unknown preset names the shipped
    ones."""
    assert (PAPER_SETTINGS, STORM_LIKE, PLANAR_DEFAULTS) == (preset("paper"), preset("storm_like"), preset("planar"))
    cfg = load_config(overrides=STORM_LIKE)
    assert (cfg.mppi.method, cfg.mppi.samples, cfg.mppi.steps, cfg.horizon.fixed_dt2_s, cfg.cost.tracking.form) == \
        ("conventional", 500, 30, 0.02, "eq43")
    with pytest.raises(ConfigError) as err:
        preset("storm")
    assert err.value.field == "preset" and "storm_like" in err.value.valid


@pytest.mark.parametrize("overrides, expect", [
    ([], "on"),
    (['mppi.method="conventional"'], "off"),
    (['mppi.method="spline"'], "off"),
    (["mppi.samples=5"], "off"),  # too few for the zero, braking and three landing samples plus one random
    (["mppi.samples=6"], "on"),
])
def test_auto_goal_target_and_informed_samples_apply_to_single_instance_only(overrides, expect):
    """goal_ik / informed "auto" resolve to "on" only where they can run; explicit "on" elsewhere is an error."""
    cfg = load_config(overrides=overrides)
    assert (cfg.mppi.goal_ik.mode, cfg.mppi.informed.mode) == (expect, expect)
    if expect == "off" and overrides[0].startswith("mppi.method"):
        with pytest.raises(ConfigError, match="mppi.informed.mode"):
            load_config(overrides=[*overrides, 'mppi.informed.mode="on"'])


def test_file_then_overrides_then_flags(tmp_path):
    """A TOML file sets values, --set overrides it, and explicit flag values override both."""
    path = tmp_path / "c.toml"
    path.write_text('[mppi]\nsamples = 64\nsigma = [1, 1, 1, 1, 1, 1, 1]\n[cost.tracking]\nw_pos = 5.0\n'
                    '[law]\nform = "integrated_reference"\n')
    cfg = load_config(path, ["mppi.samples=96", "cost.limits.rho_lim=5"], {"mppi.steps": 32})
    assert cfg.mppi.samples == 96 and cfg.mppi.steps == 32
    assert cfg.mppi.sigma == (1.0,) * 7
    assert cfg.cost.tracking.w_pos == 5.0 and cfg.cost.limits.rho_lim == 5
    assert cfg.law.form == "integrated_reference"


@pytest.mark.parametrize("override, field", [
    ("mppi.samples=0", "mppi.samples"),
    ("mppi.samples=1.5", "mppi.samples"),
    ("mppi.sigma=[1, 2]", "mppi.sigma"),
    ("mppi.sigma=[1, 1, 1, 1, 1, 1, -1]", "mppi.sigma"),
    ("mppi.temperature=0", "mppi.temperature"),
    ("mppi.discount=1.5", "mppi.discount"),
    ("mppi.coarse_steps=100", "mppi.coarse_steps"),
    ("horizon.mode=\"adaptive\"", "horizon.mode"),
    ("horizon.e_b1=0.001", "horizon.e_b1"),
    ("cost.tracking.b2_m=0.001", "cost.tracking.b2_m"),
    ("cost.damping.enabled=1", "cost.damping.enabled"),
    ("server.device=\"gpu\"", "server.device"),
    ("server.endpoint=\"localhost\"", "server.endpoint"),
    ("robot.endpoint=\"tcp://127.0.0.1:*\"", "robot.endpoint"),
    ("robot.mode=\"fast\"", "robot.mode"),
    ("robot.deadline_us=2000", "robot.deadline_us"),
    ("robot.start_q=[0, 0, 0]", "robot.start_q"),
    ("robot.period_s=\"abc\"", "robot.period_s"),  # not a TypeError from a limit computed from it
    ("robot.period_s=true", "robot.period_s"),  # not robot.watchdog_ms, whose lower limit is one period
    ("robot.period_s=0", "robot.period_s"),
    ("law.form=\"other\"", "law.form"),
    ("safety.contact_brake=1", "safety.contact_brake"),
    ("safety.contact_clear_ms=0", "safety.contact_clear_ms"),
    ("safety.contact_clear_ms=1e6", "safety.contact_clear_ms"),
    ("safety.obstacle_margin_m=-0.01", "safety.obstacle_margin_m"),
    ("safety.obstacle_margin_m=\"1cm\"", "safety.obstacle_margin_m"),
    ("safety.self_brake=1", "safety.self_brake"),
    ("safety.self_margin_m=0", "safety.self_margin_m"),
    ("safety.self_margin_m=0.6", "safety.self_margin_m"),
    ("safety.self_margin_m=nan", "safety.self_margin_m"),
    ("plant.stop_obstacles_on_contact=\"yes\"", "plant.stop_obstacles_on_contact"),
    ("mppi.kernels.precision=\"float16\"", "mppi.kernels.precision"),
    ("mppi.kernels.precision=64", "mppi.kernels.precision"),
    ("mppi.no_such_field=1", "mppi.no_such_field"),
    ("nosection.x=1", "nosection"),
    ("mppi.informed.mode=\"yes\"", "mppi.informed.mode"),
    ("mppi.informed.fractions=[0.5, 0]", "mppi.informed.fractions"),
    ("mppi.informed.iterations=0", "mppi.informed.iterations"),
    ("mppi.informed.guide_w=-1", "mppi.informed.guide_w"),
    ("mppi.goal_ik.mode=1", "mppi.goal_ik.mode"),
    ("mppi.goal_ik.moving_goal_guide=1", "mppi.goal_ik.moving_goal_guide"),
    ("mppi.goal_ik.restarts=0", "mppi.goal_ik.restarts"),
    ("mppi.goal_ik.tol_m=0", "mppi.goal_ik.tol_m"),
    ("mppi.goal_ik.seed=-1", "mppi.goal_ik.seed"),
    ("mppi.goal_ik.no_such_field=1", "mppi.goal_ik.no_such_field"),
    ("mppi.kernels.graph=\"sometimes\"", "mppi.kernels.graph"),
    ("mppi.kernels.fusion=\"partial\"", "mppi.kernels.fusion"),
    ("mppi.kernels.block_dim=48", "mppi.kernels.block_dim"),
    ("mppi.kernels.rollout_block_dim=16", "mppi.kernels.rollout_block_dim"),
])
def test_bad_value_names_field_and_valid_range(override, field):
    """Each invalid value raises ConfigError naming the dotted field and what would be valid (a sub-table's field
    by its full path: mppi.goal_ik.restarts)."""
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert err.value.field == field
    assert "expected" in str(err.value) and field in str(err.value)


@pytest.mark.parametrize("old, new", sorted(MOVED_KEYS.items()))
def test_a_flat_mppi_key_of_before_the_sub_tables_names_its_new_key(old, new, tmp_path):
    """Every [mppi] key that moved into a sub-table is refused, by --set and in a file, with one line that names the
    new key ("mppi.goal_ik_restarts is now mppi.goal_ik.restarts"); the new key takes the same value."""
    value = getattr(getattr(load_config().mppi, new.split(".")[0]), new.split(".")[1])
    text = toml_value(value)
    path = tmp_path / "old.toml"
    path.write_text(f"[mppi]\n{old} = {text}\n")
    for load in (lambda: load_config(overrides=[f"mppi.{old}={text}"]), lambda: load_config(path)):
        with pytest.raises(ConfigError) as err:
            load()
        assert err.value.field == f"mppi.{old}" and f"mppi.{old} is now mppi.{new}" in str(err.value)
        assert "\n" not in str(err.value)
    assert load_config(overrides=[f"mppi.{new}={text}"]) == load_config()


def test_the_moved_keys_are_exactly_the_sub_tables_fields():
    """MOVED_KEYS (what the loader refuses and the results pages read old records by) maps onto every field of
    [mppi.informed], [mppi.goal_ik] and [mppi.kernels] once, and no old key is a field of [mppi] any more."""
    fields = {f"{name}.{f.name}" for name, cls in (("informed", InformedConfig), ("goal_ik", GoalIKConfig),
                                                   ("kernels", KernelsConfig)) for f in dataclasses.fields(cls)}
    assert sorted(MOVED_KEYS.values()) == sorted(fields)
    mppi_fields = {f.name for f in dataclasses.fields(Config().mppi)}
    assert not (set(MOVED_KEYS) - {"informed", "goal_ik"}) & mppi_fields


@pytest.mark.parametrize("overrides, field", [
    (['mppi.informed.mode="on"', "mppi.samples=5"], "mppi.samples"),  # the zero, braking, 3 landing and 1 random row
    (['mppi.goal_ik.mode="on"', 'mppi.method="spline"'], "mppi.goal_ik.mode"),
    (['mppi.informed.mode="on"', 'mppi.method="conventional"'], "mppi.informed.mode"),
])
def test_the_checks_across_mppi_and_its_sub_tables(overrides, field):
    """[mppi] checks its sub-tables' modes against its method and samples, naming the sub-table's field."""
    with pytest.raises(ConfigError) as err:
        load_config(overrides=overrides)
    assert err.value.field == field


@pytest.mark.parametrize("name", ["informed", "goal_ik", "kernels"])
def test_a_sub_table_built_in_code_must_be_its_dataclass(name):
    """MPPIConfig(informed="on") (the flat form, in Python) is a ConfigError naming mppi.informed, not an
    AttributeError from deep inside the checks."""
    with pytest.raises(ConfigError) as err:
        MPPIConfig(**{name: "on"})
    assert err.value.field == f"mppi.{name}" and f"[mppi.{name}] table" in err.value.valid


def test_sub_tables_as_toml_tables_and_dotted_keys(tmp_path):
    """[mppi.goal_ik] as its own table, or goal_ik.restarts = ... under [mppi] (TOML's dotted keys), load alike;
    "auto" modes resolve in [mppi] (on for single_instance), an explicit mode stays as given."""
    table, dotted = tmp_path / "table.toml", tmp_path / "dotted.toml"
    table.write_text('[mppi]\nsamples = 64\n\n[mppi.goal_ik]\nrestarts = 8\n\n[mppi.informed]\nmode = "off"\n'
                     '\n[mppi.kernels]\nblock_dim = 64\n')
    dotted.write_text('[mppi]\nsamples = 64\ngoal_ik.restarts = 8\ninformed.mode = "off"\nkernels.block_dim = 64\n')
    a, b = load_config(table), load_config(dotted)
    assert a == b and a.mppi.goal_ik.restarts == 8 and a.mppi.kernels.block_dim == 64
    assert (a.mppi.goal_ik.mode, a.mppi.informed.mode) == ("on", "off")


def test_override_syntax():
    """--set takes section.field=value with a TOML value; a bare word is a string."""
    assert parse_override("mppi.samples=256") == ("mppi.samples", 256)
    assert parse_override("law.form=integrated_reference") == ("law.form", "integrated_reference")
    with pytest.raises(ConfigError):
        parse_override("samples=256")


def test_missing_and_malformed_files(tmp_path):
    """A missing or malformed file is a ConfigError naming --config."""
    with pytest.raises(ConfigError, match="--config"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[mppi\n")
    with pytest.raises(ConfigError, match="--config"):
        load_config(bad)


def test_config_is_frozen():
    """Configurations cannot be changed after validation."""
    cfg = Config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.mppi.samples = 3  # type: ignore[misc]


def test_solver_may_bind_any_port():
    """The solver endpoint may use port '*' (any free port)."""
    assert load_config(overrides=['server.endpoint="tcp://127.0.0.1:*"']).server.endpoint.endswith(":*")


@pytest.mark.parametrize("override, field, hint", [
    ("mppi.sampels=10", "mppi.sampels", "did you mean mppi.samples?"),
    ("mpi.samples=10", "mpi", "did you mean mppi?"),
    ("cost.tracking.w_pos_x=1.0", "cost.tracking.w_pos_x", "did you mean cost.tracking.w_pos?"),
])
def test_a_misspelt_key_is_answered_with_the_nearest_names(override, field, hint):
    """An unknown key names itself and the nearest known keys of its table, not the whole table."""
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert err.value.field == field and err.value.valid.endswith(hint)
    assert "one of" not in str(err.value)


def test_an_unknown_key_near_nothing_lists_its_tables_keys():
    """With no name near the unknown one, every key of its table is listed (sorted)."""
    with pytest.raises(ConfigError) as err:
        load_config(overrides=["law.zzz=1"])
    names = sorted(f.name for f in dataclasses.fields(load_config().law))
    assert err.value.field == "law.zzz" and err.value.valid == f"a known key of [law]: one of {names}"
