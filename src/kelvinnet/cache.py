"""Where kelvinnet keeps what it compiles: the user's cache directory, never the install.

numba's ``cache=True`` writes beside the source, in the package's ``__pycache__``:
inside site-packages, which a system or container install cannot write (numba then
tries ``~/.cache/numba``, and with neither usable the decorated function cannot even be
defined).  :func:`install` puts a cache locator in front of numba's own that sends
the compiled code of every function defined in kelvinnet's source files (and in the
sources it prints, :func:`printed_module`) to :func:`cache_dir`; other packages'
functions keep numba's usual places.

The directory is ``$KELVINNET_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/kelvinnet``,
else ``~/.cache/kelvinnet``.  Where it cannot be created or written, a private
temporary directory is used for the life of the process: everything still compiles,
and is only not reused by the next process.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import importlib.util
import os
import shutil
import sys
import tempfile
from functools import lru_cache
from pathlib import Path
from types import ModuleType
from typing import Callable

__all__ = ["cache_dir", "install", "printed_module", "numba_cache_dir", "derived"]

_PACKAGE = Path(__file__).resolve().parent


def cache_dir() -> Path:
    """The user's kelvinnet cache directory (not created here)."""
    env = os.environ.get("KELVINNET_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "kelvinnet"


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
        return True
    except OSError:
        return False


@lru_cache(maxsize=1)
def _root() -> Path:
    """:func:`cache_dir` when usable, else a temporary directory removed at exit
    (resolved once per process, so one process never mixes the two)."""
    path = cache_dir()
    if _writable(path):
        return path
    tmp = Path(tempfile.mkdtemp(prefix="kelvinnet-cache-"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    return tmp


def numba_cache_dir() -> Path:
    """Where numba's compiled code for kelvinnet's functions goes."""
    return _root() / "numba"


def _printed_dir() -> Path:
    return _root() / "printed"


@lru_cache(maxsize=None)
def _ours(py_file: str) -> bool:
    # Once per file and process: numba asks for every decorated function (dozens at
    # import), and resolving the path costs a few stat calls each time.
    try:
        path = Path(py_file).resolve()
    except OSError:
        return False
    return path.is_relative_to(_PACKAGE) or path.is_relative_to(_printed_dir().resolve())


@lru_cache(maxsize=1)
def _compiled_sources_stamp() -> str:
    """A hash of every kelvinnet source file that uses numba.  numba keys a cached
    function by its own file only, so a cached caller would keep a stale copy of an
    edited callee in another file (the callbacks compile in the linear algebra of
    :mod:`kelvinnet.assembly.compiled`); with this in every stamp, editing any of
    them recompiles all."""
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        text = path.read_bytes()
        if b"numba" in text:
            digest.update(path.relative_to(_PACKAGE).as_posix().encode() + b"\0" + text)
    return digest.hexdigest()


@lru_cache(maxsize=None)
def _ensure_writable(path: str) -> None:
    """numba's check that a cache folder can be written (it raises ``OSError`` if
    not), once per folder and process rather than once per decorated function."""
    os.makedirs(path, exist_ok=True)
    tempfile.TemporaryFile(dir=path).close()


@lru_cache(maxsize=1)
def install() -> bool:
    """Put the kelvinnet locator first in numba's list (once per process); ``False``
    when this numba has no such list (then numba's own places are used)."""
    try:
        from numba.core import caching
        base = (caching._SourceFileBackedLocatorMixin, caching._CacheLocator)
        classes = caching.CacheImpl._locator_classes
    except (ImportError, AttributeError):
        return False

    class KelvinnetCacheLocator(*base):
        """kelvinnet's functions, cached under :func:`numba_cache_dir`, in a subfolder
        per source folder (as numba's user-wide locator does)."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = str(numba_cache_dir() / self.get_suitable_cache_subpath(py_file))

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return (super().get_source_stamp(), _compiled_sources_stamp())

        def ensure_cache_path(self):
            _ensure_writable(self._cache_path)

        @classmethod
        def from_function(cls, py_func, py_file):
            if not (os.path.exists(py_file) and _ours(py_file)):
                return None
            self = cls(py_func, py_file)
            try:
                self.ensure_cache_path()
            except OSError:
                return None
            return self

    classes.insert(0, KelvinnetCacheLocator)
    return True


def printed_module(source: str, kind: str, depends_on: tuple[str, ...] = ()) -> ModuleType:
    """Import generated ``source`` from a file in the cache named by its hash, so that
    numba can cache what it defines (``cache=True``) and a later process finds it.

    numba keys a cached function by its file's content and not by what it calls, so
    the hash also covers the source files of ``depends_on`` (module names whose
    functions the generated code compiles in)."""
    install()
    digest = hashlib.sha256(source.encode())
    for name in depends_on:
        spec = importlib.util.find_spec(name)
        digest.update(Path(spec.origin).read_bytes())
    key = f"{kind}_{digest.hexdigest()[:24]}"
    folder = _printed_dir()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{key}.py"
    if not path.exists() or path.read_text() != source:
        # Written under a unique name and renamed: concurrent processes never see
        # half a file.
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "w") as fh:
            fh.write(source)
        os.replace(tmp, path)
    name = f"kelvinnet_printed_{key}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


#: The sources whose code decides what :func:`derived` keeps: the symbolic derivation
#: and its printing (relative to the package), and sympy's release file.
_DERIVATION_SOURCES = ("cache.py", "model/elastic.py", "model/strain.py",
                       "symbolic/__init__.py", "symbolic/expressions.py", "symbolic/loops.py")


@lru_cache(maxsize=1)
def _derivation_stamp() -> str:
    """A hash of the package's symbolic and printing sources and of sympy's release
    (found, not imported): editing either, or another sympy, invalidates every
    :func:`derived` entry."""
    digest = hashlib.sha256()
    for rel in _DERIVATION_SOURCES:
        digest.update(rel.encode() + b"\0" + (_PACKAGE / rel).read_bytes())
    spec = importlib.util.find_spec("sympy")
    if spec is not None and spec.submodule_search_locations:
        release = Path(list(spec.submodule_search_locations)[0]) / "release.py"
        digest.update(release.read_bytes() if release.exists() else b"?")
    return digest.hexdigest()


def _derived_dir() -> Path:
    return _root() / "derived"


def derived(kind: str, key: str, build: Callable[[], object]) -> object:
    """What ``build()`` returns (JSON data: the printed source of a link law's code),
    kept on disk under ``kind`` and ``key`` so that a later process need not import
    sympy to derive it again.

    ``key`` must name everything the result depends on besides the package's own
    symbolic sources, which :func:`_derivation_stamp` covers.  The file holds the full
    key and stamp and is used only when both match; one that cannot be read or
    written (a read-only cache directory) only means ``build()`` runs."""
    stamp = _derivation_stamp()
    name = hashlib.sha256(f"{kind}\0{key}\0{stamp}".encode()).hexdigest()[:32]
    path = _derived_dir() / f"{kind}_{name}.json"
    try:
        entry = json.loads(path.read_text())
        if entry["kind"] == kind and entry["key"] == key and entry["stamp"] == stamp:
            return entry["value"]
    except (OSError, ValueError, KeyError, TypeError):
        pass
    value = build()
    text = json.dumps({"kind": kind, "key": key, "stamp": stamp, "value": value})
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # A unique name, then renamed: concurrent processes never see half a file.
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except OSError:
        pass
    return value
