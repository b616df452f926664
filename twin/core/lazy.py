"""Heavy dependencies imported where they are first used, not when the twin is imported.

python-control (and the scipy.signal it pulls in) takes ~1.5 s to import, longer than a scenario
needs to parse its arguments and show its first progress line. Modules that use it bind the name
with :func:`lazy_import`: a stand-in module whose first attribute access (``control.ss(...)``)
imports the real one through :func:`importlib.import_module`, under the import system's own
locks (so threads may race for it safely), as scientific Python's ``lazy_loader`` does for
scikit-image. The stand-in is never put in ``sys.modules``: any other ``import control`` gets
the real module.
"""

from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType


class LazyModule(ModuleType):
    """A module that imports ``name`` on its first attribute access and then holds its attributes.

    Parameters
    ----------
    name : str
        The dotted name of the module it stands for, e.g. ``"scipy.signal"``.
    """

    def __init__(self, name: str):
        super().__init__(name)
        self.__dict__["_lazy_name"] = name

    def __getattr__(self, attr: str):
        module = importlib.import_module(self.__dict__["_lazy_name"])
        self.__dict__.update({k: v for k, v in vars(module).items() if k not in ("__name__", "__spec__")})
        return getattr(module, attr)


def lazy_import(name: str) -> ModuleType:
    """The module ``name``, imported on its first attribute access.

    Parameters
    ----------
    name : str
        An installed module, e.g. ``"control"`` or ``"scipy.signal"``.

    Raises
    ------
    ModuleNotFoundError
        ``name`` is not installed (found out at once, not at first use).
    """
    if importlib.util.find_spec(name) is None:
        raise ModuleNotFoundError(f"No module named {name!r}", name=name)
    return LazyModule(name)
