"""Gamepad backends that exist on Linux only."""
