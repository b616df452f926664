"""afm-twin: a physics-backed digital twin of a fast spiral-scanning AFM stage.

One call runs one image on the twin (:func:`twin.image`)::

    import twin
    result = twin.image(quick=True)
    print(result.quality()["planned"])

Units at the Python API: lateral lengths µm, heights/deflections nm, time s, frequency Hz,
angular frequency rad/s, voltage V. MuJoCo runs in µm / ms / µg; :mod:`twin.core.units` converts.
The names below are imported when first used (``import twin`` itself stays light).
"""

__version__ = "0.1.0"

from twin.core.versions import warn_unsupported as _warn_unsupported

# one warning (per process) naming every fast-moving dependency (MuJoCo, Rerun) installed outside
# its tested range
_warn_unsupported()

#: the names a user needs, and the modules they come from (imported at first use)
_EXPORTS = {
    "image": "twin.imaging.entry",
    "ScanResult": "twin.imaging.result",
    "ImagingConfig": "twin.imaging.settings",
    "StageConfig": "twin.core.parameters",
    "ConfigError": "twin.core.errors",
    "SimulationError": "twin.core.errors",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    if name in _EXPORTS:
        import importlib

        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'twin' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
