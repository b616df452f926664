"""Importing code a user names on the command line: a dotted module or a ``.py`` file
(``--plugin``, ``--controller``, ``z.controller``), and the scenario scripts."""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from pathlib import Path

from twin.core.errors import ConfigError, require


def load_file(path: str | os.PathLike, module_name: str):
    """Execute the Python file ``path`` as the module ``module_name`` (registered in
    ``sys.modules``, so its classes pickle and its dataclasses resolve) and return it.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.py`` file.
    module_name : str
        The name it gets in ``sys.modules``.
    """
    spec = importlib.util.spec_from_file_location(module_name, Path(path))
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(module_name, None)
        raise
    return module


def is_file_name(name: str) -> bool:
    """Whether ``name`` names a file (ends in ``.py`` or has a path separator), not a dotted module.

    Parameters
    ----------
    name : str
        What the user gave.
    """
    return name.endswith(".py") or os.sep in name or "/" in name


def import_module_or_file(name: str, label: str, prefix: str = "afm_twin_plugin"):
    """Import a dotted module name (on ``sys.path`` or in the current folder) or a ``.py`` file.

    Parameters
    ----------
    name : str
        ``package.module`` or ``path/to/file.py``.
    label : str
        How errors start, e.g. ``"--plugin my_patterns"``.
    prefix : str
        A file is imported as the module ``{prefix}_{stem}``.

    Raises
    ------
    ConfigError
        ``"{label}: file not found"``, or ``"{label}: {error type}: {message}"`` when the
        module itself fails to import.
    """
    try:
        if is_file_name(name):
            path = Path(name)
            if not path.is_file():
                raise ConfigError(f"{label}: file not found")
            return load_file(path, f"{prefix}_{path.stem}")
        if os.getcwd() not in sys.path:
            sys.path.append(os.getcwd())
        return importlib.import_module(name)
    except ConfigError:
        raise
    except Exception as exc:  # the module's own error, named
        raise ConfigError(f"{label}: {type(exc).__name__}: {exc}") from None


def load_factory(spec: str, option: str, prefix: str, required: tuple[str, ...]):
    """The callable named by ``MODULE:FACTORY`` (a dotted module or a ``.py`` file), checked to
    take at least the ``required`` positional parameters.

    Parameters
    ----------
    spec : str
        ``MODULE:FACTORY``.
    option : str
        The option that named it, for the errors (e.g. ``"--controller"``).
    prefix : str
        A file is imported as the module ``{prefix}_{stem}``.
    required : tuple of str
        Names of the parameters the factory must take, for the error.

    Returns
    -------
    (callable, set of str)
        The factory and the names of the parameters it accepts (empty if not inspectable).

    Raises
    ------
    ConfigError
        The spec has no ``:``, the module cannot be imported, it has no such callable, or the
        callable takes too few parameters.
    """
    import inspect

    if not isinstance(spec, str) or ":" not in spec:
        raise ConfigError(f"{option} expects MODULE:FACTORY, got {spec!r}")
    mod_name, _, fac_name = spec.rpartition(":")
    module = import_module_or_file(mod_name, f"{option} {spec}: cannot import {mod_name}", prefix=prefix)
    factory = getattr(module, fac_name, None)
    if not callable(factory):
        raise ConfigError(f"{option} {spec}: {mod_name} has no callable {fac_name}")
    try:
        accepted = set(inspect.signature(factory).parameters)
    except (TypeError, ValueError):
        return factory, set()
    require(len(accepted) >= len(required), f"{option} {spec}: the factory must take ({', '.join(required)})")
    return factory, accepted
