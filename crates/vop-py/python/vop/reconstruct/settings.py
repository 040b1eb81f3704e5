"""What a :func:`vop.reconstruct` call asks for: checked once (every user error a ``VopError`` with
code 1, before any work), fingerprinted (the state of an output folder), and turned into
pycolmap's options objects."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

PathLike = Union[str, "os.PathLike[str]"]

MATCHERS = ("colmap", "vop")
MAPPERS = ("incremental", "global")
RELAX_MODES = ("auto", "never", "always")
DEVICES = ("auto", "cpu", "cuda")
# Options vop sets per component itself: a user's value would be overwritten, so it is refused.
_OWNED = {"image_names", "num_threads", "random_seed", "mapper.num_threads", "mapper.random_seed",
          "init_image_id1", "init_image_id2"}


def error(message: str, code: int = 1) -> Exception:
    """A ``VopError`` with the CLI's convention: code 1 for the caller's input, 2 for a failure."""
    from .._native import VopError  # noqa: PLC0415

    e = VopError(message)
    e.code = code  # type: ignore[attr-defined]
    return e


def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """``{"mapper": {"init_min_num_inliers": 50}}`` → ``{"mapper.init_min_num_inliers": 50}``."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def nest(flat: dict[str, Any]) -> dict:
    """The inverse of :func:`flatten` (what pycolmap's ``mergedict`` takes)."""
    out: dict = {}
    for key, v in flat.items():
        *path, last = key.split(".")
        node = out
        for p in path:
            node = node.setdefault(p, {})
        node[last] = v
    return out


def _plain(v: Any) -> Any:
    """A JSON value for the fingerprint (paths and enums as text)."""
    if isinstance(v, (bool, int, float, str)) or v is None:
        return v
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return str(v)


def _pipeline_options(pycolmap, mapper: str):
    return pycolmap.IncrementalPipelineOptions() if mapper == "incremental" else pycolmap.GlobalPipelineOptions()


def user_mapper_options(pycolmap, mapper: str, given: Any) -> dict[str, Any]:
    """The mapper options the user set, as dotted keys: a dict (nested or dotted) is taken as
    given; a pycolmap options object contributes what differs from pycolmap's defaults. Each key
    is tried on a fresh options object, so an unknown one is refused by name before any work."""
    if given is None:
        return {}
    default = flatten(_pipeline_options(pycolmap, mapper).todict())
    if isinstance(given, dict):
        flat = flatten(nest(flatten(given)))
    elif hasattr(given, "todict"):
        if type(given) is not type(_pipeline_options(pycolmap, mapper)):
            raise error(f"mapper_options: a {type(given).__name__} does not configure the {mapper} mapper")
        flat = {k: v for k, v in flatten(given.todict()).items() if _plain(v) != _plain(default.get(k))}
    else:
        raise error(f"mapper_options: a dict or a pycolmap options object, not {type(given).__name__}")
    owned = sorted(set(flat) & _OWNED)
    if owned:
        raise error(f"mapper_options: {', '.join(owned)} are set by vop per scene (threads= and seed= set the others)")
    for key, value in flat.items():
        probe = _pipeline_options(pycolmap, mapper)
        try:
            probe.mergedict(nest({key: value}))
        except (AttributeError, TypeError, ValueError) as e:
            raise error(f"mapper_options: {key}={value!r} is not an option of pycolmap's {mapper} mapper ({e})") from e
    return flat


@dataclass(frozen=True)
class Settings:
    """Every choice that decides the models (threads, device, logging and the keep_* flags do
    not); its :meth:`fingerprint` is stored with the output and compared on the next call."""

    seed: int
    matcher: str
    mapper: str
    relax: str
    max_features: int
    top_k: int
    max_rounds: int
    pairs_per_round: int
    max_pairs_per_image: float
    camera_model: Optional[str]
    single_camera: bool
    mapper_options: dict = field(default_factory=dict)
    pairs_options: dict = field(default_factory=dict)
    # The user's database= (its path, size and modification time), or None.
    database: Optional[dict] = None

    def as_dict(self) -> dict:
        d = asdict(self)
        d["mapper_options"] = {k: _plain(v) for k, v in sorted(self.mapper_options.items())}
        d["pairs_options"] = {k: _plain(v) for k, v in sorted(self.pairs_options.items())}
        return d

    def fingerprint(self) -> str:
        text = json.dumps(self.as_dict(), sort_keys=True)
        return hashlib.blake2b(text.encode(), digest_size=16).hexdigest()

    def changes_from(self, old: dict) -> list[str]:
        """``key: old → new`` for every setting that differs from a stored :meth:`as_dict`."""
        new = self.as_dict()
        return [f"{k}: {old.get(k)!r} → {new.get(k)!r}" for k in sorted(set(new) | set(old))
                if new.get(k) != old.get(k)]


def check(pycolmap, *, seed, matcher, mapper, relax, max_features, top_k, max_rounds, pairs_per_round,
          max_pairs_per_image, camera_model, single_camera, mapper_options, database, device, threads,
          pairs_options) -> Settings:
    """The call's keywords checked, one ``VopError`` naming the first wrong one."""
    for name, value, allowed in (("matcher", matcher, MATCHERS), ("mapper", mapper, MAPPERS),
                                 ("relax", relax, RELAX_MODES), ("device", device, DEVICES)):
        if value not in allowed:
            raise error(f"{name} must be one of {', '.join(map(repr, allowed))}, not {value!r}")
    for name, value, low in (("max_features", max_features, 1), ("top_k", top_k, 1), ("max_rounds", max_rounds, 0),
                             ("pairs_per_round", pairs_per_round, 1), ("threads", threads, 0)):
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
            raise error(f"{name} must be an integer ≥ {low}, not {value!r}")
    if not isinstance(max_pairs_per_image, (int, float)) or max_pairs_per_image <= 0:
        raise error(f"max_pairs_per_image must be a positive number, not {max_pairs_per_image!r}")
    if camera_model is not None and camera_model not in pycolmap.CameraModelId.__members__:
        models = ", ".join(m for m in pycolmap.CameraModelId.__members__ if m != "INVALID")
        raise error(f"camera_model {camera_model!r} is not a COLMAP camera model ({models})")
    if device == "cuda" and not pycolmap.has_cuda:
        raise error("device='cuda': this pycolmap was built without CUDA (pip's wheel is CPU-only); use 'auto' or 'cpu'")
    db = None
    if database is not None:
        p = Path(database)
        if not p.is_file():
            raise error(f"{os.fspath(database)}: no such database")
        st = p.stat()
        db = {"path": str(p.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns}
    return Settings(seed=int(seed), matcher=matcher, mapper=mapper, relax=relax, max_features=max_features,
                    top_k=top_k, max_rounds=max_rounds, pairs_per_round=pairs_per_round,
                    max_pairs_per_image=float(max_pairs_per_image), camera_model=camera_model,
                    single_camera=bool(single_camera),
                    mapper_options=user_mapper_options(pycolmap, mapper, mapper_options),
                    pairs_options=dict(pairs_options), database=db)


def device_of(pycolmap, device: str):
    return {"auto": pycolmap.Device.auto, "cpu": pycolmap.Device.cpu, "cuda": pycolmap.Device.cuda}[device]
