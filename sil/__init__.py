"""Software-in-the-loop rig for the chaotic gear transmission: plant, chaos analysis, bus and runner."""

__version__ = "0.1.0"
