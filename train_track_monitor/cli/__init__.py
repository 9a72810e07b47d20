"""``train-track-monitor``: argument parsing and printing only. May import pipeline and the core."""
from .main import main

__all__ = ["main"]
