"""chainwatch: tension distribution estimation and chain-fault detection for scraper conveyors.

Dependency arrows run one way: conveyor description -> linear model -> observer -> estimation ->
detection -> reports/CLI; the virtual prototype depends on the conveyor description only.

The names below are imported on first use (PEP 562), so ``import chainwatch`` and the command
line's ``--help`` load neither numpy nor scipy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from chainwatch.conveyor import Conveyor, list_presets, load_conveyor
    from chainwatch.errors import ChainwatchError, ConfigError, ModelError, PointError
    from chainwatch.model import ChainModel

__all__ = [
    "ChainModel",
    "ChainwatchError",
    "ConfigError",
    "Conveyor",
    "ModelError",
    "PointError",
    "list_presets",
    "load_conveyor",
]

__version__ = "0.1.0"

_EXPORTS = {
    "ChainModel": "chainwatch.model",
    "ChainwatchError": "chainwatch.errors",
    "ConfigError": "chainwatch.errors",
    "Conveyor": "chainwatch.conveyor",
    "ModelError": "chainwatch.errors",
    "PointError": "chainwatch.errors",
    "list_presets": "chainwatch.conveyor",
    "load_conveyor": "chainwatch.conveyor",
}


def lazy_exports(module_name: str, exports: dict[str, str], namespace: dict[str, Any]):
    """A module ``__getattr__`` (PEP 562) importing each name of ``exports`` (name -> module)
    on first access and keeping it in ``namespace``; other names raise AttributeError (so that
    ``from package import submodule`` still finds submodules)."""

    def __getattr__(name: str) -> Any:
        source = exports.get(name)
        if source is None:
            raise AttributeError(f"module {module_name!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(source), name)
        namespace[name] = value
        return value

    return __getattr__


__getattr__ = lazy_exports(__name__, _EXPORTS, globals())
