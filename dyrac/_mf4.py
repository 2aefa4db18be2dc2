"""python-can's MF4 support, loaded when an ``.mf4`` file is opened rather than at ``import can``.

python-can imports ``can.io.mf4`` at ``import can``, and that module imports
asammdf (with pandas, pyarrow and canmatrix behind it) whenever asammdf is
installed: about half a second before any command could start, although only
``.mf4`` frame logs need it.

:func:`install` (run by ``import dyrac``, before anything imports ``can``)
adds an import hook for ``can.io.mf4`` alone: the module is executed with
``asammdf`` hidden, so it defines its classes in their "asammdf missing"
form, and the ``__init__`` of :class:`can.MF4Writer` and
:class:`can.MF4Reader` is wrapped to execute the module once more, this
time with asammdf, before the first file is opened. The classes python-can
registered for ``.mf4`` (``can.Logger``, ``can.LogReader``) keep working:
their methods read the module's globals, which that second execution fills.
Without asammdf installed the second execution changes nothing and
python-can raises its own error, as it would have.

Nothing changes when ``can`` or asammdf were imported before ``dyrac``.
"""

from __future__ import annotations

import functools
import importlib.abc
import importlib.machinery
import sys
import threading
import types
from typing import Any, Sequence, cast

_MODULE = "can.io.mf4"
_lock = threading.Lock()


class _DeferredLoader(importlib.abc.Loader):
    """Executes ``can.io.mf4`` without asammdf; :func:`load` executes it again with it."""

    def __init__(self, loader: importlib.abc.Loader) -> None:
        self.loader = loader
        self.module: types.ModuleType | None = None
        self.complete = False

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType | None:
        return self.loader.create_module(spec)

    def exec_module(self, module: types.ModuleType) -> None:
        if self.module is not None or "asammdf" in sys.modules:  # a reload, or already paid for
            self.module = module
            self.loader.exec_module(module)
            self.complete = True
            return
        self.module = module
        sys.modules["asammdf"] = None  # type: ignore[assignment]  # "import asammdf" raises ImportError
        try:
            self.loader.exec_module(module)
        finally:
            if sys.modules.get("asammdf", 0) is None:
                del sys.modules["asammdf"]
        for name in ("MF4Writer", "MF4Reader"):
            cls = getattr(module, name, None)
            if isinstance(cls, type):
                _load_first(cls, self)

    def load(self) -> None:
        with _lock:
            if self.complete or self.module is None:
                return
            self.complete = True
            self.loader.exec_module(self.module)


def _load_first(cls: type, loader: _DeferredLoader) -> None:
    init = cast(Any, cls).__init__  # the class's own or inherited initialiser

    @functools.wraps(init)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        loader.load()
        init(self, *args, **kwargs)

    cls.__init__ = __init__  # type: ignore[misc]


class _Finder(importlib.abc.MetaPathFinder):
    """Finds ``can.io.mf4`` as the other finders do and hands it to :class:`_DeferredLoader`."""

    def __init__(self) -> None:
        self.loader: _DeferredLoader | None = None

    def find_spec(self, fullname: str, path: Sequence[str] | None,
                  target: types.ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if fullname != _MODULE or self.loader is not None:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                break
        else:
            return None
        if spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        self.loader = _DeferredLoader(spec.loader)
        spec.loader = self.loader
        return spec


_finder = _Finder()


def install() -> None:
    """Defer asammdf until an ``.mf4`` file is opened (no effect once ``can`` was imported)."""
    if _MODULE in sys.modules or "can" in sys.modules or _finder in sys.meta_path:
        return
    sys.meta_path.insert(0, _finder)


def loaded() -> bool:
    """Whether python-can's MF4 module has its asammdf (imported, or deferred and since loaded)."""
    module = sys.modules.get(_MODULE)
    return module is not None and getattr(module, "asammdf", None) is not None


def load() -> None:
    """Load python-can's MF4 support with asammdf now (what opening an ``.mf4`` file does)."""
    if _finder.loader is not None:
        _finder.loader.load()
