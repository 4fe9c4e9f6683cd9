"""Optional dependencies: a missing one is a one-line error naming the extra that brings it."""

from __future__ import annotations

import importlib

from actsense.engine.errors import ConfigError

EXTRAS = {
    "dask": "dask",
    "distributed": "dask",
    "pyarrow": "report",
    "matplotlib": "report",
    "imageio": "report",
    "PIL": "report",
}


def require(module: str, what: str):
    """Import ``module`` or raise a ConfigError: '<what> needs <module>: pip install 'actsense[extra]''."""
    try:
        return importlib.import_module(module)
    except ImportError:
        extra = EXTRAS.get(module.split(".")[0], "dask")
        raise ConfigError(f"{what} needs {module.split('.')[0]}: pip install 'actsense[{extra}]'") from None


def available(module: str) -> bool:
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True
