"""Where a site's records live, and which run they belong to.

Every launch of a site is a *run* with its own id and its own folder::

    <data dir>/runs/<run id>/cc.sqlite          the command center's database
    <data dir>/runs/<run id>/cc.robot-<id>.journal.sqlite   each robot's journal
    <data dir>/runs/<run id>/logs/<node>.log    the node logs
    <data dir>/runs/<run id>/run.json           what the run is (site, start, scenario)

The data dir is ``$UWB_DATA_DIR``, else ``$XDG_STATE_HOME/uwb-rescue``, else
``~/.local/state/uwb-rescue``: never the current directory, so a second run
never reads the first one's victims, and nothing lands in a git checkout.
A run id is ``<UTC start, YYYYmmddTHHMMSSZ>-<site>`` (made unique with a
suffix), or one the user gives.  A command center restarted within a run opens
the same database and resumes it; ``--resume`` resumes the newest run (or the
one named).
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["data_dir", "RunPaths", "new_run", "resume_run", "find_run", "check_run_id", "list_runs"]

_RUN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,80}$")


def check_run_id(run_id: str) -> str:
    """A run id: 1-80 characters of ``[A-Za-z0-9_.-]`` (it names a folder)."""
    if not isinstance(run_id, str) or not _RUN_ID.match(run_id) or run_id in (".", ".."):
        raise ValueError(f"invalid run id {run_id!r}: use 1-80 characters from A-Z a-z 0-9 _ . -")
    return run_id


def data_dir(override: str | Path | None = None) -> Path:
    """The folder every run's records go to (see the module's docstring)."""
    if override is not None:
        return Path(override).expanduser().resolve()
    if os.environ.get("UWB_DATA_DIR"):
        return Path(os.environ["UWB_DATA_DIR"]).expanduser().resolve()
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return (Path(state).expanduser() / "uwb-rescue").resolve()


@dataclass(frozen=True)
class RunPaths:
    run_id: str
    folder: Path

    @property
    def db(self) -> Path:
        return self.folder / "cc.sqlite"

    @property
    def logdir(self) -> Path:
        return self.folder / "logs"

    @property
    def meta(self) -> Path:
        return self.folder / "run.json"

    def info(self) -> dict:
        try:
            return json.loads(self.meta.read_text())
        except (OSError, ValueError):
            return {"run_id": self.run_id}


def _runs(root: Path) -> Path:
    return root / "runs"


def list_runs(root: Path) -> list[RunPaths]:
    """The runs under a data dir, oldest first (by the start time each recorded)."""
    runs = [RunPaths(p.name, p) for p in _runs(root).glob("*") if p.is_dir() and _RUN_ID.match(p.name)]
    return sorted(runs, key=lambda r: (r.info().get("started_unix", 0.0), r.run_id))


def new_run(root: Path, site: str, run_id: str | None = None, scenario: str | None = None) -> RunPaths:
    """A new run's folder; ``run_id`` if given (refused if that run exists: resume it instead)."""
    now = time.time()
    if run_id is None:
        base = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(now)) + f"-{site}"
        run_id, k = base, 1
        while (_runs(root) / run_id).exists():
            k += 1
            run_id = f"{base}-{k}"
    check_run_id(run_id)
    folder = _runs(root) / run_id
    if folder.exists():
        raise ValueError(f"run {run_id!r} already exists in {_runs(root)}: resume it with --resume {run_id}, "
                         f"or choose another id")
    folder.mkdir(parents=True)
    paths = RunPaths(run_id, folder)
    paths.logdir.mkdir()
    paths.meta.write_text(json.dumps({"run_id": run_id, "site": site, "started_unix": now,
                                      "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(now)),
                                      "scenario": scenario}, indent=1) + "\n")
    return paths


def find_run(root: Path, run_id: str | None = None, site: str | None = None) -> RunPaths:
    """An existing run: the one named, else the newest (of ``site`` when given)."""
    if run_id is not None:
        check_run_id(run_id)
        folder = _runs(root) / run_id
        if not folder.is_dir():
            raise ValueError(f"no run {run_id!r} in {_runs(root)}")
        return RunPaths(run_id, folder)
    runs = [r for r in list_runs(root) if site is None or r.info().get("site") == site]
    if not runs:
        raise ValueError(f"no run to resume in {_runs(root)}" + (f" for site {site!r}" if site else ""))
    return runs[-1]


def resume_run(root: Path, run_id: str | None = None, site: str | None = None) -> RunPaths:
    """:func:`find_run`, its log folder made if missing."""
    paths = find_run(root, run_id, site)
    paths.logdir.mkdir(parents=True, exist_ok=True)
    return paths
