"""Where the scenario scripts are: the ``twin.scenarios`` data package (an installed wheel or
an editable install) or ``scenarios/`` of a source checkout."""

from __future__ import annotations

from pathlib import Path

from twin.core.errors import ConfigError, suggestion
from twin.core.user_code import is_file_name, load_file
from twin.core.resources import data_dir


def scenarios_dir() -> Path:
    """The folder of the scenario scripts (``scenarios/``)."""
    return data_dir("twin.scenarios", "scenarios", "imaging.py")


def scenario_names() -> list[str]:
    """Names of the scenario scripts (``imaging``, ``frf``, ...), sorted."""
    return sorted(p.stem for p in scenarios_dir().glob("*.py") if not p.stem.startswith("_"))


def scenario_script(name_or_path: str) -> Path:
    """The script of a scenario given by name (``imaging``) or by path (``my/scan.py``).

    Parameters
    ----------
    name_or_path : str
        A scenario name (:func:`scenario_names`) or the path of a script.
    """
    p = Path(name_or_path)
    if is_file_name(name_or_path):
        if not p.is_file():
            raise ConfigError(f"scenario script not found: {p}")
        return p.resolve()
    s = scenarios_dir() / f"{name_or_path}.py"
    if not s.is_file() or name_or_path.startswith("_"):
        names = scenario_names()
        raise ConfigError(
            f"unknown scenario {name_or_path!r}{suggestion(name_or_path, names)}; known: "
            f"{', '.join(names)} (or give a script path)"
        )
    return s


def load_scenario(name_or_path: str):
    """Import a scenario script as a module (its ``main(argv)`` runs it).

    Parameters
    ----------
    name_or_path : str
        A scenario name or the path of a script.
    """
    path = scenario_script(name_or_path)
    module = load_file(path, f"afm_twin_scenario_{path.stem}")
    if not callable(getattr(module, "main", None)):
        raise ConfigError(f"scenario script {path} has no main(argv) function")
    return module
