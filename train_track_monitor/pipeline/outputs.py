"""Output folders of the offline commands."""
from __future__ import annotations

from pathlib import Path


def output_folder(out: str | Path, overwrite: bool) -> Path:
    """An output folder that is new, empty, or may be written over (``--overwrite``)."""
    out_dir = Path(out)
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise ValueError(f"{out_dir} exists and is not empty (use --overwrite)")
    return out_dir
