"""Drivers: what `actsense serve` moves. Each implements `Driver` (base.py).

A driver is found by name: a built-in (``DRIVERS``: name -> "module:Class", imported only when
chosen, so a driver's optional dependency is needed only by who uses it), else an installed
plugin (entry point group ``actsense.drivers``), else a ``module:Class`` path.

A driver class may define ``add_arguments(parser)`` (a staticmethod adding its own
``actsense serve`` options; built-ins only) and ``from_args(args)`` (a classmethod building it
from the parsed options; the default calls the class with no arguments). ``actsense serve``
itself provides ``--task``, ``--seed`` and ``--true-pose`` for simulated drivers.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from actsense.primitives.errors import ActsenseError

from actsense.engine.link.drivers.base import Contact, Driver, DriverInfo, DriverLimits, MoveResult

ENTRY_POINT_GROUP = "actsense.drivers"

# name -> "module:Class" of the built-in drivers
DRIVERS: dict[str, str] = {
    "sim": "actsense.engine.link.drivers.sim:SimDriver",
    "ur": "actsense.engine.link.drivers.ur:URDriver",  # Universal Robots through ur_rtde (docs/ur.md)
    "physics": "actsense.engine.link.drivers.physics:PhysicsDriver",  # the PyBullet probe (docs/backends.md)
}


def _import(path: str, what: str) -> type:
    module, sep, name = path.partition(":")
    if not sep or not module or not name:
        raise ActsenseError(f"--driver {what}: expected a registered name or module:Class")
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise ActsenseError(f"--driver {what}: cannot import {module}: {exc}") from None
    cls = getattr(mod, name, None)
    if not isinstance(cls, type) or not issubclass(cls, Driver):
        raise ActsenseError(f"--driver {what}: {path} is not a Driver class (actsense.engine.link.drivers.base.Driver)")
    return cls


def plugin_names() -> list[str]:
    return sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))


def resolve_driver(name: str) -> type[Driver]:
    """The Driver class for a registered name, a plugin's entry point name, or module:Class."""
    if name in DRIVERS:
        return _import(DRIVERS[name], name)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            try:
                cls = ep.load()
            except ImportError as exc:
                raise ActsenseError(f"--driver {name}: the plugin's module does not import: {exc}") from None
            if not isinstance(cls, type) or not issubclass(cls, Driver):
                raise ActsenseError(f"--driver {name}: entry point {ep.value} is not a Driver class")
            return cls
    if ":" in name:
        return _import(name, name)
    known = sorted(set(DRIVERS) | set(plugin_names()))
    raise ActsenseError(f"--driver {name}: unknown driver; known: {', '.join(known)} (or module:Class)")


def build_driver(name: str, args) -> Driver:
    """Resolve ``name`` and build the driver from the parsed `actsense serve` options."""
    cls = resolve_driver(name)
    from_args = getattr(cls, "from_args", None)
    return from_args(args) if from_args is not None else cls()


__all__ = [
    "DRIVERS",
    "ENTRY_POINT_GROUP",
    "resolve_driver",
    "build_driver",
    "plugin_names",
    "Driver",
    "DriverInfo",
    "DriverLimits",
    "MoveResult",
    "Contact",
]
