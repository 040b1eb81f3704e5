"""The output folder in COLMAP's layout, written so that no stop loses a finished model:
``sparse/K`` is scene K's model, written to a temporary folder and renamed into place as soon as
the scene's model changes; ``partial/K_J`` its other models, only on request; ``scenes.csv``."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterable, Optional


def _swap_in(fresh: Path, dst: Path) -> None:
    """Renames ``fresh`` to ``dst``; an existing ``dst`` is moved aside first and removed after, so
    at every moment ``dst`` is the old model or the new one (or, between two renames, the old one
    sits beside it)."""
    old: Optional[Path] = None
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old-{os.getpid()}")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(dst, old)
    os.replace(fresh, dst)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_model(model: Any, dst: Path) -> None:
    """``model`` in COLMAP's binary layout at ``dst``, atomically."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    fresh = Path(tempfile.mkdtemp(prefix=f".{dst.name}.tmp-", dir=dst.parent))
    try:
        model.write(str(fresh))
        _swap_in(fresh, dst)
    except BaseException:
        shutil.rmtree(fresh, ignore_errors=True)
        raise


def publish(out: Path, scene: int, model: Any) -> Path:
    """Scene ``scene``'s model at ``out/sparse/scene``."""
    dst = out / "sparse" / str(scene)
    write_model(model, dst)
    return dst


def publish_partial(out: Path, scene: int, models: Iterable[Any]) -> list[Path]:
    """A scene's other models (those the scene's model does not hold) at ``out/partial/K_J``."""
    paths = []
    for j, m in enumerate(models, start=1):
        dst = out / "partial" / f"{scene}_{j}"
        write_model(m, dst)
        paths.append(dst)
    return paths


def remove_stale(out: Path, scenes: set[int], keep_partial: bool) -> None:
    """Removes ``sparse/J`` of scenes this call did not map (an earlier call's), left-over
    temporary folders, and ``partial/`` unless it was asked for."""
    sparse = out / "sparse"
    if sparse.is_dir():
        for d in sparse.iterdir():
            if d.name.startswith(".") or not (d.name.isdigit() and int(d.name) in scenes):
                shutil.rmtree(d, ignore_errors=True) if d.is_dir() else d.unlink()
    if not keep_partial:
        shutil.rmtree(out / "partial", ignore_errors=True)


def write_scenes_csv(path: Path, labels: dict[str, Optional[str]]) -> None:
    """``image,scene`` per photo (``scene_K`` or empty: vop's ``--scenes`` format), atomically."""
    tmp = path.with_name(f".{path.name}.tmp")
    lines = ["image,scene"] + [f"{n},{labels[n] or ''}" for n in sorted(labels)]
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)
