"""Detector models on disk (the edge): a refitted likelihood test as JSON.

``python bench/detection.py --write-model FILE`` writes one; robots load it with
``--detector-model FILE`` (``python -m robot``, ``deploy/run_site.py``,
``bench/victims.py``).  The format is :meth:`common.detection.detector.DetectorParams.to_dict`.
"""

from __future__ import annotations

import json
from pathlib import Path

from common.detection.detector import DetectorParams

__all__ = ["load_detector", "save_detector"]


def load_detector(path: str | Path) -> DetectorParams:
    """Read and validate a detector model; ``ValueError`` names the file and the reason."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as exc:
        raise ValueError(f"{p}: cannot read detector model: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not valid JSON: {exc}") from None
    try:
        return DetectorParams.from_dict(data)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from None


def save_detector(params: DetectorParams, path: str | Path) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(params.to_dict(), indent=1))
