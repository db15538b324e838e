"""Where numba keeps hstid's compiled kernels (the ``@njit(cache=True)`` functions).

numba caches a kernel in the ``NUMBA_CACHE_DIR`` folder if that is set, else in the
``__pycache__`` folder beside the kernel's module, else in its user-wide cache
(``$XDG_CACHE_HOME/numba`` or ``~/.cache/numba`` on Linux); with none of them writable,
decorating the kernel raises ("cannot cache function ... no locator available"). A
read-only install run by a user without a writable home (a container, a service account)
is that case. There, :func:`choose` picks ``$XDG_CACHE_HOME/hstid/numba``, then a folder
``hstid-<uid>/numba`` of the system temp folder (created private to the user, refused if
anyone else owns it or can write it), and points ``NUMBA_CACHE_DIR`` at it; with none
writable, the kernels run uncached (compiled anew in each process). Either is said on one
line of stderr.

:func:`install` (called by ``hstid/__init__``) makes that choice when numba is first
imported, through an import hook, so ``import hstid`` and the commands that compile nothing
neither check folders nor print anything; if numba is already imported, it chooses at once.
"""

from __future__ import annotations

import os
import stat
import sys

__all__ = ["CacheChoice", "choose", "install"]

#: The package's folder (plain ``os.path``: ``import hstid`` stays free of pathlib and
#: dataclasses, some 10 ms).
_PACKAGE = os.path.dirname(os.path.abspath(__file__))


class CacheChoice:
    """Where the compiled kernels are cached.

    Attributes
    ----------
    mode : {"numba", "folder", "off"}
        "numba": numba's own places work (or ``NUMBA_CACHE_DIR`` is set); "folder": in
        ``folder`` through ``NUMBA_CACHE_DIR``; "off": not cached.
    folder : str
        The cache folder for mode "folder", else "".
    note : str
        The line said on stderr ("" for mode "numba").
    """

    __slots__ = ("mode", "folder", "note")

    def __init__(self, mode: str, folder: str = "", note: str = "") -> None:
        self.mode, self.folder, self.note = mode, folder, note

    def __repr__(self) -> str:
        return f"CacheChoice({self.mode!r}, {self.folder!r})"


def install() -> None:
    """Have :func:`choose` applied before hstid's first kernel is decorated: when numba is
    first imported, or at once if it already is."""
    if "numba" in sys.modules:
        _apply_imported(choose())
    elif not any(isinstance(finder, _BeforeNumba) for finder in sys.meta_path):
        sys.meta_path.insert(0, _BeforeNumba())


def choose(environ: dict[str, str] | None = None) -> CacheChoice:
    """Where the kernels can be cached, for the environment ``environ`` (default: this
    process's); creates the folders it tries, as numba would."""
    environ = os.environ if environ is None else environ
    if environ.get("NUMBA_CACHE_DIR"):
        return CacheChoice("numba")
    if all(_writable(folder) for folder in _in_tree_folders()):
        return CacheChoice("numba")
    user = _numba_user_cache(environ)
    if user is not None and _writable(user):
        return CacheChoice("numba")
    unwritable = f"the package's __pycache__ folders and numba's user cache {user}"
    tried = []
    for folder, private in _fallback_folders(environ):
        tried.append(folder)
        if _private_parent(folder) if private else _writable(folder):
            return CacheChoice(
                "folder",
                folder,
                f"compiled kernels are cached in {folder} ({unwritable} cannot be written; "
                f"NUMBA_CACHE_DIR chooses another)",
            )
    return CacheChoice(
        "off",
        note=f"compiled kernels are not cached, so each run compiles them anew ({unwritable}, "
        f"{', '.join(tried) or 'a temp folder'} cannot be written; set NUMBA_CACHE_DIR to a writable folder)",
    )


class _BeforeNumba:
    """An import hook that applies :func:`choose` just before numba is first imported (numba
    reads ``NUMBA_CACHE_DIR`` when its config module is imported), then removes itself."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "numba":
            return None
        sys.meta_path.remove(self)
        choice = choose()
        _say(choice)
        if choice.mode == "folder":
            os.environ["NUMBA_CACHE_DIR"] = choice.folder
        elif choice.mode == "off":
            import importlib.util

            spec = importlib.util.find_spec("numba")  # by the other finders
            if spec is not None and spec.loader is not None:
                spec.loader = _ThenUncached(spec.loader)
                return spec
        return None


class _ThenUncached:
    """numba's loader, followed by :func:`_turn_caching_off` once numba is imported."""

    def __init__(self, loader) -> None:
        self._loader = loader

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module) -> None:
        module.__loader__ = module.__spec__.loader = self._loader
        self._loader.exec_module(module)
        _turn_caching_off()


def _apply_imported(choice: CacheChoice) -> None:
    """Apply ``choice`` to a numba already imported (its config read)."""
    _say(choice)
    if choice.mode == "folder":
        import numba.core.config

        os.environ["NUMBA_CACHE_DIR"] = choice.folder
        numba.core.config.CACHE_DIR = choice.folder  # read when a kernel is decorated
    elif choice.mode == "off":
        _turn_caching_off()


def _turn_caching_off() -> None:
    """Kernels decorated after this call keep numba's null cache (``cache=True`` then compiles in
    each process instead of failing for want of a writable folder)."""
    from numba.core.dispatcher import Dispatcher

    Dispatcher.enable_caching = _keep_null_cache


def _keep_null_cache(self) -> None:
    """``Dispatcher.enable_caching`` without a cache: the dispatcher's ``NullCache`` stays."""


def _say(choice: CacheChoice) -> None:
    if choice.note:
        print(f"hstid: note: {choice.note}", file=sys.stderr)


def _in_tree_folders() -> list[str]:
    """The ``__pycache__`` folder of every folder of the package holding a module: where numba
    caches a kernel first."""
    folders = []
    for root, dirs, files in os.walk(_PACKAGE):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        if any(f.endswith(".py") for f in files):
            folders.append(os.path.join(root, "__pycache__"))
    return folders


def _numba_user_cache(environ) -> str | None:
    """numba's user-wide cache folder (``appdirs.user_cache_dir`` of "numba")."""
    if sys.platform == "win32":
        base = environ.get("LOCALAPPDATA")
        return os.path.join(base, "numba", "Cache") if base else None
    if sys.platform == "darwin":
        return os.path.join(os.path.expanduser("~/Library/Caches"), "numba")
    return os.path.join(environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "numba")


def _fallback_folders(environ) -> list[tuple[str, bool]]:
    """The folders tried for the cache when numba's own are not writable, each with whether
    its parent must be private to this user (one in a shared temp folder)."""
    import tempfile

    out = []
    if environ.get("XDG_CACHE_HOME"):
        out.append((os.path.join(environ["XDG_CACHE_HOME"], "hstid", "numba"), False))
    try:
        temp = tempfile.gettempdir()
    except OSError:  # no usable temp folder at all
        return out
    out.append((os.path.join(temp, f"hstid-{_user_id()}", "numba"), True))
    return out


def _user_id() -> str:
    if hasattr(os, "getuid"):
        return str(os.getuid())
    import getpass

    return getpass.getuser()


def _writable(folder: str) -> bool:
    """Whether ``folder`` exists or can be made, and takes a file: numba's own test."""
    import tempfile

    try:
        os.makedirs(folder, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        return False
    return True


def _private_parent(folder: str) -> bool:
    """Whether ``folder`` is writable under a parent folder made for this user only (mode
    0700): a parent that another user owns or can write is refused, since numba loads
    what it finds in its cache."""
    parent = os.path.dirname(folder)
    try:
        if not os.path.lexists(parent):
            os.mkdir(parent, 0o700)
        st = os.lstat(parent)
    except OSError:
        return False
    if not stat.S_ISDIR(st.st_mode) or st.st_mode & 0o022:
        return False
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return False
    return _writable(folder)
