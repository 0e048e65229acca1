"""Name -> localizer factory: built-ins, `register`, entry points and ``module:Class``.

Third-party packages expose localizers through the entry-point group
``beliefloc.localizers`` (``name = "pkg.module:Factory"``); they are imported only when
first asked for by name, and an import failure names the plugin.
"""

from __future__ import annotations

import importlib
import inspect
from importlib.metadata import entry_points
from typing import Any, Callable

from .base import Localizer

__all__ = ["register", "make", "available", "ENTRY_POINT_GROUP"]

ENTRY_POINT_GROUP = "beliefloc.localizers"

Factory = Callable[..., Localizer]
# Built-ins are "module:attr" strings so that importing `localizers` stays cheap (the
# neural localizer pulls in torch).
_BUILTIN: dict[str, str] = {
    "uniform": "localizers.uniform:UniformLocalizer",
    "neural": "localizers.neural:NeuralLocalizer",
    "markov": "localizers.markov:MarkovLocalizer",
}
_REGISTERED: dict[str, Factory] = {}
# What resolve() imported (built-ins, plugins, "module:attr" paths): a cache, not a
# registration, so a path tried once is not listed by available() or taken as a name.
_LOADED: dict[str, Factory] = {}


def register(name: str, factory: Factory | str, *, overwrite: bool = False) -> None:
    """Make ``make(name, ...)`` call ``factory(...)`` (a class, a callable or a
    ``"module:attr"`` string)."""
    if not isinstance(name, str) or not name:
        raise TypeError(f"localizer name must be a non-empty string, got {name!r}")
    if not (callable(factory) or (isinstance(factory, str) and ":" in factory)):
        raise TypeError(f"factory for {name!r} must be callable or 'module:attr', got {factory!r}")
    if not overwrite and (name in _REGISTERED or name in _BUILTIN):
        raise ValueError(f"localizer {name!r} is already registered; pass overwrite=True to replace it")
    _LOADED.pop(name, None)
    if isinstance(factory, str):
        _BUILTIN[name] = factory
        _REGISTERED.pop(name, None)
    else:
        _REGISTERED[name] = factory


def _entry_points() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def available() -> list[str]:
    """All names ``make`` accepts (built-in, registered, installed plugins)."""
    return sorted(set(_BUILTIN) | set(_REGISTERED) | set(_entry_points()))


def _import_path(path: str, what: str) -> Any:
    module, _, attr = path.partition(":")
    try:
        obj = importlib.import_module(module)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except Exception as exc:
        raise ImportError(f"localizer {what!r} could not be loaded from {path!r}: "
                          f"{type(exc).__name__}: {exc}") from exc
    return obj


def resolve(name: str) -> Factory:
    """The factory behind ``name`` (imports it if needed)."""
    if not isinstance(name, str):
        raise TypeError(f"localizer name must be a string, got {type(name).__name__}")
    if name in _REGISTERED:
        return _REGISTERED[name]
    if name in _LOADED:
        return _LOADED[name]
    if name in _BUILTIN:
        factory = _import_path(_BUILTIN[name], name)
    elif ":" in name:  # a user plugin given as module:Class
        factory = _import_path(name, name)
    else:
        eps = _entry_points()
        if name not in eps:
            base, bracket, _ = name.partition("[")
            if bracket and name.endswith("]"):
                # the command line's spec syntax, as in the README's tables
                raise ValueError(f"unknown localizer {name!r}: {base!r} with options in brackets is the command "
                                 f"line's syntax; in Python give the options as keywords, "
                                 f"localizers.make({base!r}, key=value, ...), or parse the spec with "
                                 "beliefloc_gym.evaluation.build_localizer(spec)")
            raise ValueError(f"unknown localizer {name!r}; available: {', '.join(available())} "
                             "(or give a 'module:Class' path)")
        try:
            factory = eps[name].load()
        except Exception as exc:
            raise ImportError(f"localizer plugin {name!r} ({eps[name].value}) failed to import: "
                              f"{type(exc).__name__}: {exc}") from exc
    if not callable(factory):
        raise TypeError(f"localizer {name!r} resolved to {factory!r}, which is not callable")
    _LOADED[name] = factory
    return factory


def _check_options(name: str, factory: Factory, kwargs: dict[str, Any]) -> None:
    """A TypeError naming the localizer and its options for keywords ``factory`` does not
    take: Python's own names the ``__init__`` (``Localizer.__init__()`` for a class without
    one of its own), not the localizer."""
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):     # no signature to read: the call's own error
        return
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return                          # it checks its own (markov lists the options of its mode)
    valid = sorted(p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY))
    unknown = sorted(set(kwargs) - set(valid))
    if unknown:
        what = "an unexpected keyword argument" if len(unknown) == 1 else "unexpected keyword arguments"
        raise TypeError(f"localizer {name!r} got {what} {', '.join(map(repr, unknown))}; valid: {valid or 'none'}")


def make(name: str, **kwargs: Any) -> Localizer:
    """Build a localizer by name: ``make("markov", mode="beam", headings=8)``."""
    factory = resolve(name)
    _check_options(name, factory, kwargs)
    loc = factory(**kwargs)
    if not isinstance(loc, Localizer):
        raise TypeError(f"localizer {name!r} built a {type(loc).__name__}, not a localizers.Localizer")
    if loc.name == Localizer.name:      # a class that names itself nothing: its registry name
        loc.name = name
    return loc
