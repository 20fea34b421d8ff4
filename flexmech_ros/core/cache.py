"""On-disk cache of the plant's tables, keyed by the mechanism, the mesh and the model code.

Location: ``$FLEXMECH_CACHE_DIR``, else ``$XDG_CACHE_HOME/flexmech_ros``, else
``~/.cache/flexmech_ros``. A file's name is the SHA-256 of everything its content depends
on: the mechanism description (mesh, damping, gravity included), the chart, the step and
spacing, and the source of the modules that compute it; so an edit of the model code or of a
YAML file makes a new entry, never a stale hit. Deleting the folder is always safe.
"""

import hashlib
import json
import os

import numpy as np

#: Modules whose source decides the tabulated values.
_SOURCES = ("beam", "mechanism", "kinematics", "dynamics", "kernels", "linearization", "tables",
            "systems", "atlas")


def cache_dir():
    """The cache folder (created on first use)."""
    base = os.environ.get("FLEXMECH_CACHE_DIR")
    if not base:
        xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        base = os.path.join(xdg, "flexmech_ros")
    return base


def _code_hash():
    here = os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha256()
    for name in _SOURCES:
        with open(os.path.join(here, f"{name}.py"), "rb") as fh:
            h.update(fh.read())
    return h.hexdigest()


_CODE = None


def cache_key(*parts):
    """SHA-256 of the JSON of ``parts`` and of the model code."""
    global _CODE
    if _CODE is None:
        _CODE = _code_hash()
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256((_CODE + text).encode()).hexdigest()


def exists(key):
    """Whether an entry is stored under ``key``."""
    return os.path.exists(os.path.join(cache_dir(), f"{key}.npz"))


def load(key):
    """``{name: array}`` stored under ``key``, or None (missing or unreadable: rebuilt)."""
    path = os.path.join(cache_dir(), f"{key}.npz")
    try:
        with np.load(path) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, KeyError):
        return None


def save(key, arrays):
    """Store ``arrays`` under ``key`` atomically (write to a temporary file, then rename)."""
    folder = cache_dir()
    try:
        os.makedirs(folder, exist_ok=True)
        tmp = os.path.join(folder, f".{key}.{os.getpid()}.tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, os.path.join(folder, f"{key}.npz"))
    except OSError:
        pass                                   # a cache that cannot be written only costs time


def build_tables(key, tables):
    """Read ``tables`` (objects with ``restore``, ``build`` and ``arrays``, as
    :class:`~flexmech_ros.core.tables.TermTable`) from the entry under ``key``, or build them and
    store them there (``key`` None: build only, no cache). Returns whether they came from disk."""
    stored = load(key) if key is not None else None
    if stored is not None:
        for j, table in enumerate(tables):
            table.restore({k[len(f"t{j}_"):]: v for k, v in stored.items() if k.startswith(f"t{j}_")})
        return True
    for table in tables:
        table.build()
    if key is not None:
        save(key, {f"t{j}_{k}": v for j, table in enumerate(tables) for k, v in table.arrays().items()})
    return False
