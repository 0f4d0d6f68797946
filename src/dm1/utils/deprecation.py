"""Old names kept for one release, each served with a :class:`DeprecationWarning`: moved *modules*
through a meta-path finder (:func:`install_moved_module_finder`, one module object under both names,
``python -m <old name>`` included), renamed *attributes* through a module ``__getattr__``
(:func:`renamed_attributes`)."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from collections.abc import Callable, Mapping

__all__ = ["install_moved_module_finder", "renamed_attributes"]

REMOVED_IN = "0.3"


def _warn(old: str, new: str, stacklevel: int) -> None:
    warnings.warn(
        f"{old} moved to {new}; the old name is removed in dm1 {REMOVED_IN}",
        DeprecationWarning,
        stacklevel=stacklevel + 1,
    )


class _MovedModuleLoader(importlib.abc.Loader):
    """Loads an old name as the module at its new name (one module object under both names)."""

    def __init__(self, new_name: str, new_spec: importlib.machinery.ModuleSpec):
        self.new_name, self.new_spec = new_name, new_spec

    def create_module(self, spec):
        _warn(spec.name, self.new_name, stacklevel=2)
        return importlib.import_module(self.new_name)

    def exec_module(self, module) -> None:
        module.__spec__ = self.new_spec  # the import machinery set the old name's spec on it

    def get_code(self, fullname: str):  # ``python -m <old name>`` runs the new module's code
        _warn(fullname, self.new_name, stacklevel=2)
        return self.new_spec.loader.get_code(self.new_name)


class _MovedModuleFinder(importlib.abc.MetaPathFinder):
    def __init__(self, moved: Mapping[str, str]):
        self.moved = moved

    def _new_name(self, name: str) -> str | None:
        for old, new in self.moved.items():
            if name == old or name.startswith(old + "."):
                return new + name[len(old) :]
        return None

    def find_spec(self, fullname, path=None, target=None):
        new_name = self._new_name(fullname)
        if new_name is None:
            return None
        new_spec = importlib.util.find_spec(new_name)
        if new_spec is None:
            return None
        return importlib.util.spec_from_loader(
            fullname,
            _MovedModuleLoader(new_name, new_spec),
            is_package=new_spec.submodule_search_locations is not None,
        )


def install_moved_module_finder(moved: Mapping[str, str]) -> None:
    """Serve each old module path of ``moved`` (old -> new; submodules follow) as its new module, once."""
    if not any(isinstance(finder, _MovedModuleFinder) for finder in sys.meta_path):
        sys.meta_path.insert(0, _MovedModuleFinder(moved))


def renamed_attributes(module_name: str, renames: Mapping[str, str]) -> Callable[[str], object]:
    """``__getattr__`` for module ``module_name``: ``renames`` maps each old attribute name to its new one."""

    def __getattr__(name: str) -> object:
        if name not in renames:
            raise AttributeError(f"module {module_name!r} has no attribute {name!r}")
        _warn(f"{module_name}.{name}", f"{module_name}.{renames[name]}", stacklevel=2)
        return getattr(sys.modules[module_name], renames[name])

    return __getattr__
