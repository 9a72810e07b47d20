"""Output folders of the offline commands."""
from __future__ import annotations

import tempfile
from pathlib import Path


def output_folder(out: str | Path, overwrite: bool) -> Path:
    """An output folder that is new, empty, or may be written over (``--overwrite``)."""
    out_dir = Path(out)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"{out_dir} is a file, not a folder")
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise ValueError(f"{out_dir} exists and is not empty (use --overwrite)")
    # writable? find out now, not after the work
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=out_dir).close()
    except OSError as exc:
        raise ValueError(f"cannot write in {out_dir}: {exc.strerror or exc}") from exc
    return out_dir
