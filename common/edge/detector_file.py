"""Detector models on disk (the edge): a refitted likelihood test as JSON.

``python bench/detection.py --write-model FILE`` writes one; robots load it with
``--detector-model FILE`` (``python -m robot``, ``deploy/run_site.py``,
``bench/victims.py``).  The format is :meth:`common.detection.detector.DetectorParams.to_dict`.
"""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources
from pathlib import Path

from common.detection.detector import DetectorParams

__all__ = ["default_detector", "load_detector", "save_detector", "DEFAULT_MODEL"]

#: The shipped model, a package data file in :meth:`DetectorParams.to_dict`'s format.
DEFAULT_MODEL = "detector_default.json"


@lru_cache(maxsize=1)
def default_detector() -> DetectorParams:
    """The shipped detector (``common/data/detector_default.json``), validated like any model."""
    ref = resources.files("common").joinpath("data", DEFAULT_MODEL)
    return _parse(ref.read_text(), f"common/data/{DEFAULT_MODEL}")


def load_detector(path: str | Path | None = None) -> DetectorParams:
    """Read and validate a detector model (the shipped one for ``None``); ``ValueError``
    names the file and the reason."""
    if path is None:
        return default_detector()
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ValueError(f"{p}: cannot read detector model: {exc.strerror}") from None
    return _parse(text, str(p))


def _parse(text: str, p: str) -> DetectorParams:
    try:
        data = json.loads(text)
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
