"""The primitives and events that ship with actsense, declared as plugins are: one
:class:`~actsense.engine.build.entry.Entry` per name (settings, builder, base class, check), one
module per kind. The registries (engine/build/registry.py) are filled from these declarations
first, then from installed plugins; a plugin may not take a name declared here.

Nothing here imports a primitive or numpy at import time (``actsense validate`` stays fast):
builders import what they build when they run.
"""
