"""An output folder's state: which photos (names, sizes, modification times) and which settings
made it, stored in ``reconstruct.json``, and what a new call on the same folder has to do."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from .settings import Settings, error

# The extensions vop's discovery takes (docs/formats.md), any case.
IMAGE_EXTS = {".jpg", ".jpeg", ".png"}
FORMAT = "vop-reconstruct"
VERSION = 2


def list_photos(images: Path) -> dict[str, tuple[int, int]]:
    """``{name: (size, mtime_ns)}`` of every photo under ``images`` (names relative, with ``/``:
    COLMAP's image names)."""
    if not images.is_dir():
        raise error(f"{os.fspath(images)}: not a folder of photos")
    out: dict[str, tuple[int, int]] = {}
    for root, dirs, files in os.walk(images):
        dirs.sort()
        for f in sorted(files):
            if Path(f).suffix.lower() in IMAGE_EXTS:
                p = Path(root) / f
                st = p.stat()
                out[p.relative_to(images).as_posix()] = (st.st_size, st.st_mtime_ns)
    if not out:
        raise error(f"{os.fspath(images)}: no photos (.jpg, .jpeg, .png) in it")
    return out


@dataclass
class Plan:
    """What this call does with the folder: ``fresh`` (start from nothing), ``same`` (nothing to
    compute), or ``add`` (photos added since the last call; ``new`` names them)."""

    kind: str
    previous: Optional[dict] = None
    new: list[str] = field(default_factory=list)


def read_state(out: Path) -> Optional[dict]:
    path = out / "reconstruct.json"
    if not path.exists():
        return None
    try:
        state = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise error(f"{path}: cannot read it ({e}); pass overwrite=True to start over") from e
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise error(f"{path}: not a vop reconstruct state; pass overwrite=True to start over")
    return state


def plan(out: Path, photos: dict[str, tuple[int, int]], settings: Settings, overwrite: bool) -> Plan:
    """Compares the folder's stored state with this call. Changed settings, or photos removed or
    modified since, are refused (one line naming what changed) unless ``overwrite``; an
    interrupted earlier call with the same settings starts over."""
    state = None if overwrite else read_state(out)
    if state is None:
        return Plan("fresh")
    if state.get("version") != VERSION:
        raise error(f"{out / 'reconstruct.json'}: written by an earlier vop (version {state.get('version')}); "
                    "pass overwrite=True to start over")
    fp = state.get("fingerprint", {})
    if fp.get("settings") != settings.fingerprint():
        changed = settings.changes_from(fp.get("settings_used", {}))
        raise error(f"{out}: made with other settings ({'; '.join(changed) or 'unknown'}); "
                    "pass overwrite=True to start over, or another output folder")
    old = {k: tuple(v) for k, v in fp.get("photos", {}).items()}
    gone = sorted(set(old) - set(photos))
    modified = sorted(n for n in set(old) & set(photos) if old[n] != photos[n])
    if gone or modified:
        what = [f"{len(gone)} removed (first {gone[0]})"] if gone else []
        what += [f"{len(modified)} modified (first {modified[0]})"] if modified else []
        raise error(f"{out}: photos changed since the last call: {', '.join(what)}; "
                    "pass overwrite=True to start over (adding photos needs no overwrite)")
    if not state.get("complete"):
        return Plan("fresh", previous=state)
    new = sorted(set(photos) - set(old))
    return Plan("add", previous=state, new=new) if new else Plan("same", previous=state)


def fingerprint(settings: Settings, photos: dict[str, tuple[int, int]]) -> dict:
    return {"settings": settings.fingerprint(), "settings_used": settings.as_dict(),
            "photos": {k: list(v) for k, v in sorted(photos.items())}}


def write_json(path: Path, data: dict) -> None:
    """``data`` as JSON, written to a temporary file and renamed into place."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)
