"""One rule for every registry of the packages (task specs, metrics, category parsers, simulated tasks,
agents, report tasks): a name is registered once. A second, different entry under a name already taken
is refused with a clear error instead of silently replacing the first (two tasks or agents that chose the
same name would otherwise swap each other's behaviour depending on import order). Registering the same
entry again (a module imported twice, or reloaded) is not a conflict.
"""

from __future__ import annotations

import importlib
import pkgutil


class RegistryError(ValueError):
    """A name registered twice with different entries."""


def _origin(value) -> str:
    """Where an entry was defined: ``module.qualname`` of a function or class, else of its class (of each
    part of a tuple, such as an agent's config class and factory)."""
    if isinstance(value, tuple):
        return "(" + ", ".join(_origin(v) for v in value) + ")"
    target = value if hasattr(value, "__qualname__") else type(value)
    return f"{getattr(target, '__module__', '?')}.{getattr(target, '__qualname__', '?')}"


def _same(old, new) -> bool:
    """The same entry: the very object, an equal value (a spec), or a function or class of the same definition."""
    if old is new:
        return True
    if isinstance(old, tuple) and isinstance(new, tuple):
        return len(old) == len(new) and all(_same(a, b) for a, b in zip(old, new))
    if hasattr(old, "__qualname__") and hasattr(new, "__qualname__"):
        return _origin(old) == _origin(new)
    return type(old) is type(new) and old == new


def register(registry: dict, name: str, value, what: str) -> None:
    """``registry[name] = value``, refusing a different entry under a name already taken; ``what`` names
    the registry in the error ("agent", "simulated task", ...)."""
    if name in registry and not _same(registry[name], value):
        first, second = _origin(registry[name]), _origin(value)
        how = f"by {first} and by {second}" if first != second else f"with two different {first} values"
        raise RegistryError(f"{what} '{name}' is registered twice: {how}")
    registry[name] = value


def import_submodules(package: str, path) -> list[str]:
    """Import every module of a package (``package`` its ``__name__``, ``path`` its ``__path__``), in name
    order: how a package registers its tasks or agents, so that adding one is adding its module and no
    shared file names it. Returns the modules' names."""
    names = sorted(info.name for info in pkgutil.iter_modules(path) if not info.name.startswith("_"))
    for name in names:
        importlib.import_module(f"{package}.{name}")
    return names
