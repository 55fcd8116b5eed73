"""The one content-addressed store of ibrush: derived artefacts kept by the content that determines them.

An entry lives at ``<root>/<kind>/<key>.<ext>`` (with ``shard=2``: ``<root>/<kind>/<key[:2]>/<key>.<ext>``)
in a local folder or on any fsspec URL (``s3://bucket/x``, ``gcs://...``, ``memory://...``; the
protocol's fsspec package must be installed). ``key`` is :func:`content_key` of everything the entry
depends on, so equal content finds the same entry from any process or machine and changed content
never finds a stale one. The Mitsuba reference cache (:mod:`validation.refcache`) and the studies'
result store (:mod:`validation.store`) are two stores of this kind; the library's own expensive
artefacts can be a third.

* **One hasher.** :func:`content_key` is a SHA-256 over its parts in order: ``bytes`` as they are, a
  numpy array as ``str((dtype.str, shape))`` then its C-order bytes, anything else as canonical JSON
  (sorted keys; numpy scalars and arrays as numbers and lists, tuples as lists, other objects by
  ``str``). It returns all 64 hex digits.
* **Atomic writes.** A local entry is written by :func:`ibrush.core.cache.atomic_write` (a temporary
  file in the same folder, fsync, rename); an fsspec entry goes to a temporary name beside it and is
  then moved into place (object stores write whole objects anyway). Temporary names start with a dot.
  A process killed in the middle leaves no half-written entry, and concurrent writers of one key are safe.
* **Verified on load.** An array entry (:meth:`ContentStore.put_arrays`, numpy ``.npz``) holds the
  SHA-256 of its arrays (``sha256``) beside them and a JSON ``meta`` string; :meth:`~ContentStore.get_arrays`
  recomputes it. A damaged entry (truncated, a flipped bit, unreadable, written by something else) is
  logged as a warning, counted in :attr:`ContentStore.stats` (``corrupt``), deleted and reported as
  missing, so the caller rebuilds it. A JSON entry is checked by parsing it.
* **Bounded, least recently used first.** With ``max_bytes`` set, a write that takes the entries under
  ``root`` over it deletes the least recently used ones until they are under :data:`LOW_WATER` of it
  (the entry just written is kept; files that are not entries are not counted and never deleted). Recency is a file's modification time, and a read refreshes it
  (``os.utime`` on local folders; an object store that cannot touch an object keeps its write time,
  so there the order is by write). The size is measured by one listing when a process first writes
  to a bounded store and then counted per write, so a write lists the store again only every
  ``(1 - LOW_WATER) max_bytes`` bytes (or when other processes filled it meanwhile). Temporary files
  older than an hour (left by a killed writer) are removed with the oldest entries.
  :func:`cache_limit` is the bound of the ibrush caches: ``$IBRUSH_CACHE_LIMIT`` (``"20G"``,
  ``"500M"``, bytes, or ``"none"`` for no bound), else :data:`DEFAULT_LIMIT` (10 GiB).
"""
from __future__ import annotations

import contextlib
import functools
import hashlib
import io
import json
import logging
import os
import re
import threading
import time
import uuid
from collections import Counter
from datetime import datetime
from pathlib import Path

import numpy as np

from .cache import atomic_write, cache_dir
from .errors import IbrushError

#: the bound of the ibrush caches when ``$IBRUSH_CACHE_LIMIT`` is not set: 10 GiB
DEFAULT_LIMIT = 10 * 2**30
LIMIT_VAR = "IBRUSH_CACHE_LIMIT"
#: eviction stops when the store is under this fraction of its bound
LOW_WATER = 0.9
#: a temporary file older than this (seconds) is a killed writer's leftover, removed by eviction
STALE_TMP_S = 3600.0
#: the names inside an array entry that are the store's own
RESERVED = ("meta", "sha256")

log = logging.getLogger(__name__)

_KEY = re.compile(r"[A-Za-z0-9_-]+")
_ENTRY = re.compile(r"[A-Za-z0-9_-]+\.[A-Za-z0-9]+")
_UNITS = {"": 1, "B": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def _fsspec():
    import fsspec  # deferred: its import costs about what numpy's does, and only a store on a URL needs it

    return fsspec


# --------------------------------------------------------------------------- the hasher
def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.integer, np.floating, np.bool_)):
        return x.item()
    if isinstance(x, (set, frozenset)):
        return sorted(x, key=str)
    return str(x)


def content_key(*parts) -> str:
    """The content key of ibrush: hex SHA-256 (64 digits) over ``parts`` in order (module docstring).

    ``content_key(description, *arrays)`` keys a JSON-able description and arrays;
    ``content_key(a, b)`` of arrays alone hashes their dtypes, shapes and bytes."""
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, (bytes, bytearray, memoryview)):
            h.update(p)
        elif isinstance(p, np.ndarray):
            h.update(str((p.dtype.str, p.shape)).encode())
            # C order, whatever the memory layout; a C-contiguous array is hashed in place (no copy: for the 49 MB of a
            # scan's transfer weights the copy and its page faults cost as much as the hash)
            h.update(p.data if p.flags.c_contiguous and not p.dtype.hasobject else p.tobytes())
        else:
            h.update(json.dumps(p, sort_keys=True, default=_jsonable).encode())
    return h.hexdigest()


def file_key(path) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def arrays_key(arrays: dict) -> str:
    """The checksum of an array entry: :func:`content_key` of ``name, array`` pairs in name order."""
    return content_key(*(x for name, a in sorted(arrays.items()) for x in (name.encode(), np.asarray(a))))


# --------------------------------------------------------------------------- the bound
def parse_size(text) -> int | None:
    """Bytes of a size such as ``"10G"``, ``"500 MB"``, ``"1.5GiB"`` or ``123456``; ``None`` for
    ``"none"`` / ``"off"`` / ``"unbounded"`` (no bound). Raises :class:`IbrushError` otherwise."""
    if text is None or isinstance(text, (int, float)):
        return None if text is None else int(text)
    s = str(text).strip().upper().replace(" ", "")
    if s in ("NONE", "OFF", "UNBOUNDED", "INF"):
        return None
    m = re.fullmatch(r"(\d+(?:\.\d*)?)([KMGT]?)(I?B)?", s)
    if not m:
        raise IbrushError(f"not a size: {text!r} (use e.g. 10G, 500M, a number of bytes, or none)", field=LIMIT_VAR)
    return int(float(m.group(1)) * _UNITS[m.group(2)])


def cache_limit() -> int | None:
    """The size bound of the ibrush caches: ``$IBRUSH_CACHE_LIMIT``, else :data:`DEFAULT_LIMIT`."""
    env = os.environ.get(LIMIT_VAR)
    return DEFAULT_LIMIT if env is None or not env.strip() else parse_size(env)


def _mtime(info: dict) -> float:
    """Modification time (seconds since the epoch) of an fsspec ``info`` dict, whatever its protocol calls it."""
    for k in ("mtime", "LastModified", "last_modified", "updated", "modified", "created"):
        v = info.get(k)
        if isinstance(v, (int, float)):
            return float(v)
        if isinstance(v, datetime):
            return v.timestamp()
        if isinstance(v, str):
            with contextlib.suppress(ValueError):
                return datetime.fromisoformat(v.replace("Z", "+00:00")).timestamp()
    return 0.0


# --------------------------------------------------------------------------- the store
class ContentStore:
    """Entries ``<kind>/<key>.<ext>`` under ``url`` (module docstring). Picklable (by its settings).

    ``max_bytes``: the size bound (``None``: unbounded); ``shard``: the number of leading key digits
    that name a sub-folder (``0``: none). ``stats`` counts ``hits``, ``misses``, ``puts``, ``corrupt``
    and ``evicted`` entries of this object since construction.
    """

    def __init__(self, url, *, max_bytes: int | None = None, shard: int = 0):
        self.url = str(url)
        loc = self.url[len("file://"):] if self.url.startswith("file://") else self.url
        self.local = "://" not in loc
        if self.local:  # plain os calls: a local store does not import fsspec
            self._fs = None
            self.root = os.path.abspath(os.path.expanduser(loc))
            Path(self.root).mkdir(parents=True, exist_ok=True)
        else:
            self._fs, root = _fsspec().core.url_to_fs(loc)
            self.root = root.rstrip("/")
        self.max_bytes = None if max_bytes is None else int(max_bytes)
        self.shard = int(shard)
        self.stats: Counter = Counter()
        self._size: int | None = None  # bytes under root as last counted (None: not yet)
        #: ``(path, why)`` of the last damaged entry this object removed (``None``: none yet)
        self.last_damage: tuple[str, str] | None = None
        self._lock = threading.Lock()

    def __reduce__(self):
        return (functools.partial(type(self), max_bytes=self.max_bytes, shard=self.shard), (self.url,))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.url!r})"

    @property
    def fs(self):
        """The store's fsspec file system (for a local folder made on first use)."""
        if self._fs is None:
            self._fs = _fsspec().filesystem("file")
        return self._fs

    # ------------------------------------------------------------------ paths
    def path(self, kind: str, key: str, ext: str) -> str:
        """Where the entry lives (a local path, or a path inside the fsspec file system)."""
        if not _KEY.fullmatch(key):
            raise ValueError(f"not a store key: {key!r}")
        sub = f"{key[:self.shard]}/" if self.shard else ""
        return f"{self.root}/{kind}/{sub}{key}.{ext}"

    def exists(self, kind: str, key: str, ext: str) -> bool:
        p = self.path(kind, key, ext)
        return os.path.isfile(p) if self.local else bool(self.fs.exists(p))

    def keys(self, kind: str, ext: str) -> set[str]:
        """The keys of every ``kind`` entry with extension ``ext``."""
        folder = f"{self.root}/{kind}"
        if self.local:
            names = []
            for here, subs, files in os.walk(folder):  # the folder and, when sharded, its shard folders
                names += files
                if not self.shard or here != folder:
                    subs.clear()
        else:
            try:
                names = self.fs.find(folder, maxdepth=2) if self.shard else self.fs.ls(folder, detail=False)
            except FileNotFoundError:
                return set()
        suffix = "." + ext
        out = {n.rsplit("/", 1)[-1][: -len(suffix)] for n in names if n.endswith(suffix)}
        return {k for k in out if _KEY.fullmatch(k)}

    # ------------------------------------------------------------------ bytes
    def put_bytes(self, kind: str, key: str, ext: str, data: bytes) -> str:
        """Write ``data`` atomically; returns the entry's path."""
        final = self.path(kind, key, ext)
        if self.local:
            atomic_write(final, data)
        else:
            parent = final.rsplit("/", 1)[0]
            with contextlib.suppress(Exception):  # object stores have no folders
                self.fs.makedirs(parent, exist_ok=True)
            tmp = f"{parent}/.{key}.{uuid.uuid4().hex[:12]}.tmp"
            self.fs.pipe_file(tmp, data)
            try:
                self.fs.mv(tmp, final)
            except Exception:
                with contextlib.suppress(Exception):
                    self.fs.rm(tmp)
                raise
        self.stats["puts"] += 1
        self._grew(len(data), final)
        return final

    def get_bytes(self, kind: str, key: str, ext: str) -> bytes:
        """The bytes of an entry (raises ``KeyError`` when it is missing)."""
        p = self.path(kind, key, ext)
        data = self._read(p)
        if data is None:
            raise KeyError(f"{kind}/{key}.{ext}: not in the store {self.url}")
        self._touch(p)
        return data

    # ------------------------------------------------------------------ JSON
    def put_json(self, kind: str, key: str, obj) -> str:
        return self.put_bytes(kind, key, "json", json.dumps(obj, sort_keys=True, indent=1, default=_jsonable).encode())

    def get_json(self, kind: str, key: str):
        """The parsed JSON entry (raises ``KeyError`` when it is missing or damaged; a damaged one is removed)."""
        p = self.path(kind, key, "json")
        data = self._read(p)
        if data is None:
            raise KeyError(f"{kind}/{key}.json: not in the store {self.url}")
        try:
            obj = json.loads(data)
        except ValueError as exc:
            self._damaged(p, f"not JSON ({exc})")
            raise KeyError(f"{kind}/{key}.json: damaged, removed") from None
        self._touch(p)
        return obj

    # ------------------------------------------------------------------ verified arrays
    def put_arrays(self, kind: str, key: str, arrays: dict, meta: dict | None = None, *,
                   compress: bool = False) -> str:
        """Store ``arrays`` (name -> array) and ``meta`` (JSON-ready) as ``<kind>/<key>.npz`` with their
        checksum; ``compress`` deflates the arrays (smaller, slower: worth it for bit masks, not for noise)."""
        arrays = {k: np.asarray(v) for k, v in arrays.items()}
        for k in RESERVED:
            if k in arrays:
                raise ValueError(f"array name {k!r} is reserved")
        buf = io.BytesIO()
        (np.savez_compressed if compress else np.savez)(
            buf, **arrays, meta=np.array(json.dumps(meta or {}, default=str)), sha256=np.array(arrays_key(arrays)))
        return self.put_bytes(kind, key, "npz", buf.getvalue())

    def get_arrays(self, kind: str, key: str):
        """``(arrays, meta)`` of ``<kind>/<key>.npz``, or ``None`` when it is missing or damaged (then
        removed, with a warning: module docstring; :attr:`last_damage` says what was wrong)."""
        p = self.path(kind, key, "npz")
        data = self._read(p)
        if data is None:
            self.stats["misses"] += 1
            return None
        arrays, meta, problem = _parse_arrays(data)
        if problem is not None:
            self._damaged(p, problem)
            return None
        self.stats["hits"] += 1
        self._touch(p)
        return arrays, meta

    def check_arrays(self, kind: str, key: str, check=None) -> str:
        """``"cached"``, ``"missing"`` or ``"corrupt"`` for ``<kind>/<key>.npz``, verified as
        :meth:`get_arrays` does (and by ``check(arrays)``, a problem or ``None``, when given) but changing
        nothing: a damaged entry stays, for its reader to replace."""
        data = self._read(self.path(kind, key, "npz"))
        if data is None:
            return "missing"
        arrays, _, problem = _parse_arrays(data)
        if problem is None and check is not None:
            problem = check(arrays)
        return "cached" if problem is None else "corrupt"

    # ------------------------------------------------------------------ the bound
    def usage(self) -> int:
        """Bytes of the entries and temporary files under the root (one listing)."""
        return sum(size for _, size, _, _ in self._listing())

    def evict(self, max_bytes: int | None = None, keep: str | None = None) -> int:
        """Delete the least recently used entries until the store is under ``LOW_WATER`` of
        ``max_bytes`` (default: the store's bound; nothing when it has none), never ``keep``; also
        removes stale temporary files. Returns the number of entries deleted."""
        bound = self.max_bytes if max_bytes is None else int(max_bytes)
        files = self._listing()
        total = sum(size for _, size, _, _ in files)
        now, removed = time.time(), 0
        if bound is not None and total > bound:
            target = LOW_WATER * bound
            for mtime, size, path, tmp in sorted(files):
                if total <= target:
                    break
                if path == keep or (tmp and now - mtime < STALE_TMP_S):
                    continue
                self._remove(path)
                total -= size
                removed += not tmp
            if removed:
                log.info("%s: %d least recently used entries removed (bound %d bytes)", self.url, removed, bound)
        self.stats["evicted"] += removed
        self._size = total
        return removed

    def _grew(self, n: int, written: str) -> None:
        if self.max_bytes is None:
            return
        with self._lock:
            if self._size is not None and self._size + n <= self.max_bytes:
                self._size += n
                return
            self.evict(keep=written)  # first write of this process, or over the bound as counted

    def _listing(self) -> list[tuple[float, int, str, bool]]:
        """``(mtime, size, path, temporary)`` of every entry (a file ``<kind>/.../<key>.<ext>``) and temporary
        file (its name starts with a dot) under the root; other files (say a README in the root itself) are
        neither counted nor deleted."""
        if self.local:
            out = []
            for folder, _, names in os.walk(self.root):
                for n in names if folder != self.root else ():
                    if _ENTRY.fullmatch(n) or n.startswith("."):
                        p = os.path.join(folder, n)
                        with contextlib.suppress(FileNotFoundError):
                            st = os.stat(p)
                            out.append((st.st_mtime, st.st_size, p, n.startswith(".")))
            return out
        try:
            found = self.fs.find(self.root, detail=True)
        except FileNotFoundError:
            return []
        out = []
        for p, info in found.items():
            parent, n = p.rsplit("/", 1)
            if parent.rstrip("/") == self.root or info.get("type", "file") != "file":
                continue
            if _ENTRY.fullmatch(n) or n.startswith("."):
                out.append((_mtime(info), int(info.get("size") or 0), p, n.startswith(".")))
        return out

    # ------------------------------------------------------------------ files
    def _read(self, path: str) -> bytes | None:
        try:
            if self.local:
                return Path(path).read_bytes()
            return self.fs.cat_file(path)
        except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
            return None

    def _touch(self, path: str) -> None:
        """Mark a read entry as recently used (its modification time)."""
        with contextlib.suppress(Exception):
            if self.local:
                os.utime(path)
            elif self.max_bytes is not None:
                self.fs.touch(path, truncate=False)

    def _remove(self, path: str) -> None:
        with contextlib.suppress(Exception):
            if self.local:
                os.unlink(path)
            else:
                self.fs.rm(path)

    def _damaged(self, path: str, why: str) -> None:
        self.last_damage = (path, why)
        self.stats["corrupt"] += 1
        self.stats["misses"] += 1
        log.warning("the cache entry %s was %s; removed, it is rebuilt", path, why)
        self._remove(path)


def _parse_arrays(data: bytes):
    """``(arrays, meta, problem)`` of an array entry's bytes; ``problem`` (a phrase) is ``None`` when it verifies."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files if k not in RESERVED}
            meta = json.loads(str(z["meta"])) if "meta" in z.files else {}
            digest = str(z["sha256"]) if "sha256" in z.files else None
    except Exception as exc:  # truncated or overwritten: any failure to read is damage
        return None, None, f"unreadable ({type(exc).__name__}: {exc})"
    if digest != arrays_key(arrays):
        return None, None, "without a checksum" if digest is None else "corrupt (checksum mismatch)"
    return arrays, meta, None


# --------------------------------------------------------------------------- the library's own store
_STORES: dict = {}
_STORES_LOCK = threading.Lock()


def derived_store() -> ContentStore:
    """The store of the library's derived artefacts (visibility bits, BRDF tables, T-SRBF projections,
    prepared meshes): the ibrush cache folder itself (:func:`ibrush.core.cache.cache_dir`, so visibility
    stays at ``<cache>/visibility/<key>.npz``), bounded by :func:`cache_limit` (the bound covers the whole
    folder, references included). One object per folder and bound in a process, so its size is counted once.
    The command line, the page, ``ibrush check`` and the studies all read it: an artefact is computed once
    per content on a machine."""
    where = (str(cache_dir()), cache_limit())
    with _STORES_LOCK:
        st = _STORES.get(where)
        if st is None:
            st = _STORES[where] = ContentStore(where[0], max_bytes=where[1])
        return st


def cached_arrays(kind: str, key: str, make, *, meta: dict | None = None, compress: bool = False,
                  store: ContentStore | None = None):
    """``(arrays, meta, from_store)``: the verified entry ``<kind>/<key>.npz`` of ``store`` (default
    :func:`derived_store`), else ``make()`` -> a dict of arrays (stored with ``meta``) or ``(arrays, meta)``
    (a ``meta`` known only once made), written there first. A
    damaged entry is rebuilt (with the store's warning). An entry that cannot be written (a read-only
    cache folder, a full disk) is logged and the made arrays returned."""
    st = derived_store() if store is None else store
    hit = st.get_arrays(kind, key)
    if hit is not None:
        return hit[0], hit[1], True
    made = make()
    arrays, meta = made if isinstance(made, tuple) else (made, meta or {})
    try:
        st.put_arrays(kind, key, arrays, meta, compress=compress)
    except OSError as exc:
        log.warning("could not keep %s/%s in %s (%s)", kind, key, st.url, exc)
    return arrays, meta, False
