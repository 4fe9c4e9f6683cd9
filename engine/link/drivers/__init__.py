"""Drivers: what `actsense serve` moves. Each implements `Driver` (base.py)."""
