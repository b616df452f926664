"""``afm-twin params``: every parameter with value, unit, confidence and provenance, after --config
and --set; the docs page is its markdown form."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from twin.app.params import DOCS_PAGE, docs_page, parameter_rows
from twin.core.config import describe
from twin.core.parameters import StageConfig

ROOT = Path(__file__).resolve().parents[2]


def _params(*args):
    return subprocess.run(
        [sys.executable, "-m", "twin.app.cli", "params", *args], capture_output=True, text=True, timeout=120, cwd=ROOT
    )


def test_json_lists_every_parameter_with_its_keys_and_the_set_values():
    r = _params("--format", "json", "--set", "scanner.x.f_n_hz=600", "--set", "imaging.freq_hz=15")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert all(set(row) == {"name", "value", "unit", "confidence", "provenance"} for row in rows)
    by = {row["name"]: row for row in rows}
    assert by["scanner.x.f_n_hz"]["value"] == 600.0 and by["scanner.x.f_n_hz"]["unit"] == "Hz"
    assert by["imaging.freq_hz"]["value"] == 15.0
    stage = {row["name"] for row in describe(StageConfig())}
    assert (
        stage <= set(by) and any(n.startswith("controller.y.ppf.") for n in by) and any(n.startswith("z.") for n in by)
    )
    assert all(row["confidence"] in ("sure", "likely", "guess", "choice") for row in rows), sorted(
        {row["confidence"] for row in rows}
    )


def test_toml_form_is_a_config_file_that_gives_the_same_listing(tmp_path):
    r = _params("--format", "toml", "--set", "scanner.coupling_db=-33")
    assert r.returncode == 0, r.stderr
    f = tmp_path / "all.toml"
    f.write_text(r.stdout)
    again = _params("--format", "json", "--config", str(f))
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout) == json.loads(
        _params("--format", "json", "--set", "scanner.coupling_db=-33").stdout
    )


def test_a_misspelt_name_is_refused_with_the_closest():
    r = _params("--set", "scanner.x.fn_hz=600")
    assert r.returncode == 2 and "did you mean 'scanner.x.f_n_hz'?" in r.stderr and "(--set)" in r.stderr
    r = _params("--set", "scaner.x.f_n_hz=600")
    assert r.returncode == 2 and "did you mean 'scanner'?" in r.stderr


def test_the_docs_page_is_the_listing():
    assert (ROOT / DOCS_PAGE).read_text() == docs_page(), f"regenerate: afm-twin params --format markdown > {DOCS_PAGE}"
    assert _params("--format", "markdown").stdout == docs_page()
    assert len(parameter_rows()) > 100
