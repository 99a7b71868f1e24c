"""How the repository's folders become ``apfnav.*`` packages, each module loaded once.

In a source checkout ``common/``, ``services/`` and ``tools/`` are top-level
folders (docs/contract/layout.md), while every import in apfnav names them
``apfnav.common``, ``apfnav.services`` and ``apfnav.tools`` (the installed
wheel's layout). Two import hooks make both work without loading any file twice:

- :func:`map_source_checkout` finds exactly ``apfnav.common``, ``apfnav.services``
  and ``apfnav.tools`` in the checkout's folders (no ``__path__`` widening, so
  ``apfnav.tests`` or ``apfnav.apfnav`` do not exist);
- :func:`alias_top_level` makes ``services.<name>`` (what ``python -m services.apf``
  imports from the repository root) the very module objects of ``apfnav.services.<name>``.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

FOLDERS = ("common", "services", "tools")


class _CheckoutFinder(importlib.abc.MetaPathFinder):
    """``apfnav.<folder>`` → ``<root>/<folder>/__init__.py``; submodules then follow that package's path."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        prefix, _, folder = fullname.partition(".")
        if prefix != "apfnav" or folder not in FOLDERS:
            return None
        package = self.root / folder
        return importlib.util.spec_from_file_location(
            fullname, package / "__init__.py", submodule_search_locations=[str(package)]
        )


def map_source_checkout(root: Path) -> None:
    if not any(isinstance(f, _CheckoutFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _CheckoutFinder(root))


class _AliasLoader(importlib.abc.Loader):
    """Hands out the already imported ``apfnav.<name>`` module instead of executing the file again."""

    def __init__(self, module: ModuleType) -> None:
        self.module = module
        self.own_spec = module.__spec__

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        return self.module

    def exec_module(self, module: ModuleType) -> None:
        module.__spec__ = self.own_spec  # the import system set the alias's spec; keep the module's own


class _AliasFinder(importlib.abc.MetaPathFinder):
    def __init__(self, top: str) -> None:
        self.top = top

    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        # ``__main__`` is what ``python -m`` runs as the program: it must stay a module of its own.
        if not fullname.startswith(self.top + ".") or fullname.endswith(".__main__"):
            return None
        module = importlib.import_module(f"apfnav.{fullname}")
        own = module.__spec__
        is_package = own is not None and own.submodule_search_locations is not None
        spec = importlib.machinery.ModuleSpec(fullname, _AliasLoader(module), is_package=is_package)
        if is_package:  # so that `python -m services.sim` finds services/sim/__main__.py
            spec.submodule_search_locations = list(own.submodule_search_locations)
        return spec


def alias_top_level(name: str) -> None:
    """Called by ``common/__init__.py`` and friends: make top-level ``name`` an alias of ``apfnav.<name>``."""
    if name not in FOLDERS:
        return  # imported as apfnav.<name>: nothing to do
    sys.modules[name] = importlib.import_module(f"apfnav.{name}")
    if not any(isinstance(f, _AliasFinder) and f.top == name for f in sys.meta_path):
        sys.meta_path.insert(0, _AliasFinder(name))
