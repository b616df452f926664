"""Bad configurations raise a clear ConfigError before anything is stepped."""

from __future__ import annotations

import pytest

from twin.core.config import apply_overrides, describe, load_toml, parse_set_options
from twin.core.errors import ConfigError
from twin.core.parameters import StageConfig
from twin.model.stage import Stage

from conftest import run_script


@pytest.mark.parametrize(
    "override, fragment",
    [
        ({"scanner.x.f_n_hz": -570.0}, "scanner.x.f_n_hz"),
        ({"scanner.y.f_n_hz": 0.0}, "scanner.y.f_n_hz"),
        ({"scanner.x.zeta": 0.0}, "scanner.x.zeta"),
        ({"scanner.y.zeta": -0.01}, "scanner.y.zeta"),
        ({"lever.f0_hz": -1.0}, "lever.f0_hz"),
        ({"lever.zeta": 0.0}, "lever.zeta"),
        ({"lever.preload_nm": 0.0}, "lever.preload_nm"),
        ({"lever.start_gap_nm": -1.0}, "below the surface"),
        ({"sensor.bandwidth_hz": 0.0}, "sensor.bandwidth_hz"),
        ({"physics.fs_hz": 2000.0}, ">= 4x the scanner's first resonance"),
        ({"physics.fs_hz": 30000.0}, "whole multiple"),
        ({"sample.duty": 1.5}, "sample.duty"),
        ({"sample.extent_um": 5.0}, "sample.extent_um"),
    ],
)
def test_bad_values_raise_config_error(override, fragment):
    with pytest.raises(ConfigError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        apply_overrides(StageConfig(), override)


def test_stage_validates_before_building():
    cfg = StageConfig()
    cfg.scanner.x.f_n_hz = -1.0  # bypass apply_overrides: the Stage itself must refuse
    with pytest.raises(ConfigError, match="scanner.x.f_n_hz"):
        Stage(cfg)


def test_missing_model_file():
    with pytest.raises(ConfigError, match="model file not found"):
        Stage(StageConfig(), scene_file="no_such_scene.xml")


def test_unknown_scene_and_parameter():
    with pytest.raises(ConfigError, match="scene must be one of scanner, lever"):
        Stage(StageConfig(), scene="medium")
    with pytest.raises(ConfigError, match="unknown configuration parameter"):
        apply_overrides(StageConfig(), {"scanner.x.bogus": 1})


def test_toml_and_set_overrides(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[scanner.x]\nf_n_hz = 575.0\n[lever]\npreload_nm = 10\n")
    ov = load_toml(p)
    ov.update(parse_set_options(["scanner.y.zeta=0.009"]))
    cfg = apply_overrides(StageConfig(), ov)
    assert cfg.scanner.x.f_n_hz == 575.0 and cfg.lever.preload_nm == 10.0 and cfg.scanner.y.zeta == 0.009
    assert StageConfig().scanner.x.f_n_hz == 570.0  # defaults untouched


def test_every_parameter_has_unit_and_provenance():
    rows = describe(StageConfig())
    assert len(rows) > 20
    for r in rows:
        assert r["unit"] and r["provenance"] and r["confidence"] in ("sure", "likely", "guess", "choice"), r


def test_start_outside_grating_is_refused():
    st = Stage(StageConfig(), scene="lever")
    with pytest.raises(ConfigError, match="outside the sample"):
        st.reset((50.0, 0.0))


def test_cli_help_comes_from_the_param_declarations():
    """Defaults are declared once: the imaging --help shows what ImagingConfig declares."""
    import dataclasses

    from twin.core.config import field_default, help_text
    from twin.imaging import ImagingConfig

    changed = dataclasses.make_dataclass(
        "Changed", [("freq_hz", float, dataclasses.field(default=42.0, metadata={"unit": "Hz"}))]
    )
    assert help_text(changed, "freq_hz", "scan frequency") == "scan frequency (Hz, default 42)"
    assert help_text(ImagingConfig, "curves", "curves") == f"curves (default {field_default(ImagingConfig, 'curves')})"
    assert field_default(ImagingConfig, "pattern_params") == {}


def test_a_misspelt_parameter_gets_the_closest_valid_name():
    with pytest.raises(
        ConfigError,
        match=r"unknown configuration parameter 'scanner\.x\.fn_hz' \(did you mean "
        r"'scanner\.x\.f_n_hz'\?\)",
    ):
        apply_overrides(StageConfig(), {"scanner.x.fn_hz": 600.0})


def test_a_misspelt_name_says_where_it_came_from(tmp_path):
    """--config FILE, line N or --set, after the closest valid name; a bad value too."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    toml = tmp_path / "stage.toml"
    toml.write_text("# my stage\n[scanner.x]\nzeta = 0.005\nfn_hz = 600.0\n")

    def err(*args):
        r = run_script(root / "scenarios" / "frf.py", "--quick", "--no-record", "--out", tmp_path / "o", *args)
        assert r.returncode == 2
        return r.stderr.strip().splitlines()[-1]

    line = err("--config", str(toml))
    assert "'scanner.x.fn_hz' (did you mean 'scanner.x.f_n_hz'?)" in line and f"(--config {toml}, line 4)" in line
    assert "the parameters of scanner.x are f_n_hz, gain_um_per_v, io_delay_us, zeta" in line
    assert err("--set", "scanner.x.fn_hz=1").endswith("(--set)")
    assert (
        err("--set", "scanner.y.zeta=2") == "error: scanner.y.zeta must be < 1 (a lightly damped mode), got 2.0 (--set)"
    )
    assert "scaner.x.zeta (--set) (did you mean 'scanner'?)" in err("--set", "scaner.x.zeta=0.1")


def test_toml_key_lines_follow_tables_and_inline_tables(tmp_path):
    from twin.core.config import origin_line, toml_key_lines

    p = tmp_path / "a.toml"
    p.write_text('top = 1\n[scanner]\nrange_um = 90.0\nx = {f_n_hz = 575.0}\n\n[scanner."y"]\n  zeta = 0.008  # c\n')
    lines = toml_key_lines(p)
    assert lines == {"top": 1, "scanner.range_um": 3, "scanner.x": 4, "scanner.y.zeta": 7}
    assert origin_line(lines, "scanner.x.f_n_hz") == 4 and origin_line(lines, "nowhere.q") is None


def test_a_config_run_records_the_values_used(tmp_path):
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    toml = tmp_path / "stage.toml"
    toml.write_text("[scanner.x]\nf_n_hz = 600.0\n")
    r = run_script(
        root / "scenarios" / "frf.py",
        "--quick",
        "--no-record",
        "--no-progress",
        "--config",
        toml,
        "--set",
        "scanner.y.zeta=0.009",
        "--out",
        tmp_path / "o",
    )
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["config"]["scanner"]["x"]["f_n_hz"] == 600.0 and s["config"]["scanner"]["y"]["zeta"] == 0.009
    assert s["config"]["scanner"]["x"]["zeta"] == 0.0045  # a default, recorded too
    assert s["config_origins"] == {"scanner.x.f_n_hz": f"--config {toml}, line 2", "scanner.y.zeta": "--set"}
