"""Writing a notebook's products into ``results/<notebook>/`` safely.

Everything is written to a temporary file beside its destination and moved into
place, so an interrupted run never leaves a half-written file. ``metrics.json`` is
written with sorted keys and rounded floats so that the same parameters give the
same bytes.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np


def output_dir(path) -> Path:
    """Create (if needed) and return a results folder."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    return path


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file beside it and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes owner-only files; results are for everyone to read
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _plain(value, digits: int):
    """Convert numpy scalars/arrays and round floats for stable JSON."""
    if isinstance(value, dict):
        return {str(k): _plain(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v, digits) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), digits)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if not math.isfinite(v):
            return None
        return float(f"{v:.{digits}g}")
    return value


def write_metrics(out_dir, metrics: dict, *, digits: int = 10) -> Path:
    """Write ``metrics.json`` (sorted keys, floats to ``digits`` significant digits).

    Non-finite floats become ``null``. Returns the file's path.
    """
    path = Path(out_dir) / "metrics.json"
    text = json.dumps(_plain(metrics, digits), indent=2, sort_keys=True) + "\n"
    atomic_write_bytes(path, text.encode())
    return path


def read_metrics(out_dir) -> dict:
    """Read a results folder's ``metrics.json``."""
    return json.loads((Path(out_dir) / "metrics.json").read_text())


def save_figure(fig, out_dir, name: str, *, dpi: int = 110) -> Path:
    """Save a matplotlib figure as ``<out_dir>/<name>.png`` (atomically)."""
    import io

    path = Path(out_dir) / f"{name}.png"
    buf = io.BytesIO()
    # a fixed metadata block keeps the PNG bytes reproducible
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight", metadata={"Software": None})
    atomic_write_bytes(path, buf.getvalue())
    return path


def save_array(out_dir, name: str, **arrays) -> Path:
    """Save arrays as ``<out_dir>/<name>.npz`` (atomically)."""
    import io

    path = Path(out_dir) / f"{name}.npz"
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
    return path


def save_json(out_dir, name: str, data) -> Path:
    """Save any JSON-able structure as ``<out_dir>/<name>.json`` (atomically)."""
    path = Path(out_dir) / f"{name}.json"
    atomic_write_bytes(path, (json.dumps(_plain(data, 12), indent=2, sort_keys=True) + "\n").encode())
    return path
