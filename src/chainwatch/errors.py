"""Exceptions raised by chainwatch.

Every exception subclasses a builtin (as python-control's ``control/exception.py`` does), so
callers may catch ``ValueError`` without importing chainwatch, and the CLI turns any
:class:`ChainwatchError` into a one-line message with a non-zero exit status.
"""

from __future__ import annotations


class ChainwatchError(Exception):
    """Base class of every error chainwatch raises on purpose."""


class ConfigError(ChainwatchError, ValueError):
    """A conveyor description, scenario or command-line value breaks a rule.

    The message always names the field (as a dotted path, e.g. ``chain.axial_stiffness_n``) and
    the rule it breaks.
    """


class PointError(ConfigError):
    """A contact point or element number is outside 1..n, or a point SPEC cannot be parsed."""


class ModelError(ChainwatchError, ValueError):
    """Per-element arrays do not describe a valid ring (shape, sign, odd n, ...)."""


class DataError(ChainwatchError, ValueError):
    """An array argument has the wrong shape, dtype or values; the message names the argument."""


class DesignError(ChainwatchError, ValueError):
    """An observer or reduction cannot be designed as asked; the message says why and what to
    use instead."""


class ObservabilityError(DesignError):
    """The sensor layout leaves a mode unobservable (the message names the modes)."""


class NotDetectableError(ObservabilityError):
    """An unobservable mode is not asymptotically stable: no observer can converge."""


class StoreError(ChainwatchError, RuntimeError):
    """The alarm store cannot be opened, read or written (no such file, not a store, a newer
    schema, an unreachable server, a missing driver); the message names the store."""


class UnknownAlarmError(StoreError, LookupError):
    """No stored alarm has the given id (or an id prefix matches several)."""


class TransitionError(StoreError, ValueError):
    """An alarm's life-cycle change is not allowed from its state (acknowledging a cleared
    alarm, clearing one not acknowledged); the message names the alarm, its state and who
    changed it last."""


class ConvergenceWarning(UserWarning):
    """An iterative solver or a statistical fit did not converge to its tolerance."""


class CacheWarning(UserWarning):
    """A cache entry could not be read, did not match or could not be written: it was ignored
    (the result computed afresh) and the command went on."""
