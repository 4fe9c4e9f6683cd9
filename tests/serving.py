"""`actsense serve` in a subprocess on a free loopback port (engine/link/loopback.py)."""

from actsense.engine.link.loopback import serving

__all__ = ["serving"]
