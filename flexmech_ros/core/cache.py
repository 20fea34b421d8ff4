"""On-disk cache of the tables (the plant's, ``flexmech simulate``'s), keyed by the mechanism,
the mesh and the model code.

Location: ``$FLEXMECH_CACHE_DIR``, else ``$XDG_CACHE_HOME/flexmech_ros``, else
``~/.cache/flexmech_ros``. An entry is a folder of ``.npy`` files (memory-mapped when read);
its name is the SHA-256 of everything its content depends on: the mechanism description
(mesh, damping, gravity included), the chart, the step and spacing, and the source of the
modules that compute it; so an edit of the model code or of a YAML file makes a new entry,
never a stale hit. Deleting the folder is always safe (entries of the older ``.npz`` format
are not read: delete them).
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


def _entry(key):
    """The folder of the entry under ``key``: one ``.npy`` file per array."""
    return os.path.join(cache_dir(), key)


def exists(key):
    """Whether an entry is stored under ``key``."""
    return os.path.isdir(_entry(key))


def load(key):
    """``{name: array}`` stored under ``key``, or None (missing or unreadable: rebuilt).

    The arrays are memory-mapped copy-on-write: a process reads from disk only the pages it
    touches (the cells of the configurations it visits), shares them with every other process
    on the same entry, and its own writes stay its own."""
    folder = _entry(key)
    try:
        names = [f for f in os.listdir(folder) if f.endswith(".npy")]
        out = {}
        for f in names:
            path = os.path.join(folder, f)
            try:
                # a plain ndarray on the mapping: numba's dispatch of an np.memmap (a subclass)
                # costs about 0.7 us per argument and call
                out[f[:-4]] = np.asarray(np.load(path, mmap_mode="c"))
            except ValueError:                 # an empty array cannot be mapped
                out[f[:-4]] = np.load(path)
        return out or None
    except (OSError, ValueError):
        return None


def save(key, arrays, replace=False):
    """Store ``arrays`` under ``key`` atomically (written to a temporary folder, then renamed:
    a reader sees the whole entry or none). An entry already there stays, unless ``replace``:
    it is then renamed away and removed (a process that mapped its files keeps reading them)."""
    import shutil

    folder = cache_dir()
    tmp = os.path.join(folder, f".{key}.{os.getpid()}.tmp")
    old = os.path.join(folder, f".{key}.{os.getpid()}.old")
    try:
        os.makedirs(tmp, exist_ok=True)
        for name, value in arrays.items():
            np.save(os.path.join(tmp, f"{name}.npy"), np.ascontiguousarray(value))
        if replace and os.path.isdir(_entry(key)):
            os.rename(_entry(key), old)
        os.rename(tmp, _entry(key))            # fails if another process stored it first
    except OSError:
        pass                                   # a cache that cannot be written only costs time
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)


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


class kept_tables:
    """``with kept_tables(key, tables):`` lazily filled ``tables`` (as :func:`build_tables`'s),
    their filled nodes from the entry under ``key`` and the rest filled as needed (never
    frozen), stored back on leaving when the run filled new ones, their filled nodes only
    (``flexmech simulate``: a run visits part of the range; the next run of the same case
    computes nothing it has). ``key`` None: nothing kept."""

    def __init__(self, key, tables):
        self.key, self.tables = key, tables
        self._before = 0

    def __enter__(self):
        if self.key is None:
            return self
        stored = load(self.key)
        if stored is not None:
            parts = [{k[len(f"t{j}_"):]: v for k, v in stored.items() if k.startswith(f"t{j}_")}
                     for j in range(len(self.tables))]
            for table, part in zip(self.tables, parts):
                if len(part) > 1 and len(table) == 0:     # stores beside the slots; a table
                    table.restore_filled(part)            # of this process keeps its own
        self._before = sum(len(table) for table in self.tables)
        return self

    def __exit__(self, *exc):
        if self.key is not None and sum(len(table) for table in self.tables) > self._before \
                and all(len(table) for table in self.tables):
            save(self.key, {f"t{j}_{k}": v for j, table in enumerate(self.tables)
                            for k, v in table.filled_arrays().items()}, replace=True)
        return False
