"""Registries of classes by short name, and their objects as plain ``class_path`` / ``init_args`` values.

One implementation for the zoo's metrics (:data:`zoo.MODELS`) and the learning strategies
(``ssdm_lightning.strategies.STRATEGIES``): the form a checkpoint, a YAML and LightningCLI's injection share.
Each class keeps every ``__init__`` argument as an attribute of the same name, so an object's config is read
back from it. Imports nothing beyond the standard library (``zoo`` stands alone).
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Mapping
from typing import Any, Generic, TypeVar

__all__ = [
    "Registry",
    "init_arguments",
    "registered_name",
    "class_path",
    "object_config",
    "check_arguments",
    "build_from_config",
]

T = TypeVar("T")


class Registry(dict[str, T], Generic[T]):
    """Things by short name (classes, shipped weights): a ``dict`` that names what it holds, so that every
    lookup of an unknown name is the same one-line ``ValueError`` listing the valid names.

    ``zoo.MODELS``, ``zoo.PRETRAINED``, ``ssdm_lightning.strategies.STRATEGIES`` and
    ``datamodules.DATAMODULES`` are each one.
    """

    def __init__(self, what: str, entries: Mapping[str, T]) -> None:
        super().__init__(entries)
        self.what = what

    def names(self) -> list[str]:
        """The names, sorted."""
        return sorted(self)

    def lookup(self, name: str) -> T:
        """The entry named ``name``.

        Raises:
            ValueError: ``unknown <what> 'x'; valid: a, b, c``.
        """
        if not isinstance(name, str) or name not in self:
            raise ValueError(f"unknown {self.what} {name!r}; valid: {', '.join(self.names())}")
        return self[name]


def init_arguments(cls: type) -> list[str]:
    """The keyword arguments of ``cls.__init__``, in order, following the class hierarchy: a subclass whose
    ``__init__`` passes ``**kwargs`` on to its base's states only what it changes, and takes the base's too."""
    names: list[str] = []
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None or klass is object:
            continue
        params = inspect.signature(init).parameters.values()
        names += [
            p.name
            for p in params
            if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and p.name not in names
        ]
        if not any(p.kind == p.VAR_KEYWORD for p in params):
            break
    return names


def registered_name(registry: Mapping[str, type], cls: type) -> str:
    """The name ``cls`` is registered under, else its class name."""
    return next((name for name, known in registry.items() if known is cls), cls.__name__)


def class_path(registry: Mapping[str, type], cls: type, package: str) -> str:
    """``<package>.<Class>`` for a registered class (the package exports it), else its own module path."""
    if registry.get(registered_name(registry, cls)) is cls:
        return f"{package}.{cls.__qualname__}"
    return f"{cls.__module__}.{cls.__qualname__}"


def object_config(obj: Any, registry: Mapping[str, type], package: str) -> dict[str, Any]:
    """``{"class_path": ..., "init_args": {...}}`` of ``obj``, read from its attributes."""
    cls = type(obj)
    missing = [name for name in init_arguments(cls) if not hasattr(obj, name)]
    if missing:
        raise TypeError(f"{cls.__name__} keeps no attribute for its argument(s) {', '.join(missing)}")
    return {
        "class_path": class_path(registry, cls, package),
        "init_args": {name: getattr(obj, name) for name in init_arguments(cls)},
    }


def check_arguments(cls: type, args: Mapping[str, Any], what: str | None = None) -> None:
    """``ValueError`` naming the arguments of ``args`` that ``cls`` does not take, and the ones it does."""
    unknown = sorted(set(args) - set(init_arguments(cls)))
    if unknown:
        who = f"{what} ({cls.__name__})" if what else cls.__name__
        raise ValueError(
            f"{who} does not take {', '.join(unknown)}; valid: {', '.join(init_arguments(cls)) or 'no arguments'}"
        )


def build_from_config(
    config: Mapping[str, Any], base: type, registry: Mapping[str, type], package: str, what: str
) -> Any:
    """The object of a ``class_path`` / ``init_args`` mapping, its class a subclass of ``base``.

    Raises:
        ValueError: a class that cannot be imported (the registered ones listed), is not a ``base``, or an
            argument it does not take.
    """
    path = str(config["class_path"])
    module, _, name = path.rpartition(".")
    # a registered class by any of its spellings is taken from the registry: nothing is imported for it
    registered = {
        spelling: c
        for c in registry.values()
        for spelling in (f"{package}.{c.__qualname__}", f"{c.__module__}.{c.__qualname__}", c.__qualname__)
    }
    try:
        cls = registered[path] if path in registered else getattr(importlib.import_module(module or package), name)
    except (ImportError, AttributeError):
        raise ValueError(
            f"{what} class {path!r} cannot be imported; valid: "
            f"{', '.join(class_path(registry, c, package) for c in registry.values())}"
        ) from None
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise ValueError(f"{path!r} is not a {base.__name__}")
    args = dict(config.get("init_args") or {})
    check_arguments(cls, args)
    return cls(**args)
