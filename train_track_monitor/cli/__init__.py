"""``train-track-monitor``: argument parsing and printing only. May import pipeline and the core."""
from ..pipeline.blas import limit_blas_threads

limit_blas_threads()           # before numpy is imported (pipeline/blas.py)
from .main import main  # noqa: E402

__all__ = ["main"]
