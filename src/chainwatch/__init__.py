"""chainwatch: tension distribution estimation and chain-fault detection for scraper conveyors.

Dependency arrows run one way: conveyor description -> linear model -> observer -> estimation ->
detection -> reports/CLI; the virtual prototype depends on the conveyor description only.
"""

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
