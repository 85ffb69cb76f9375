"""Learning strategies: each a loss object over banded similarity matrices, built by name or injected.

A strategy is given to :class:`~ssdm_lightning.training.module.SSDMModule` as an object (``ContrastiveDP(margin=0.3)``;
in a config ``class_path`` / ``init_args``, on the command line ``--model.strategy ContrastiveDP
--model.strategy.margin 0.3``) or by its short name (``"contrastive_dp"``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ssdm_lightning.system.accelerator import numba_available
from zoo.registry import Registry, build_from_config, check_arguments, class_path, object_config, registered_name

from ._common import StrategyArgumentError
from .base import Strategy, StrategyOutput
from .contrastive import Contrastive, contrastive_loss, contrastive_terms
from .contrastive_dp import ContrastiveDP, contrastive_dp_loss, contrastive_dp_terms, occluded_cells
from .dp import MaxMeanPath, max_mean_path, path_rows, solve_max_mean_path
from .mil import MIL, mil_loss, mil_terms
from .mil_contrastive import MILContrastive
from .supervised import Supervised, supervised_loss, supervised_terms
from .terms import BANDS, HingeTerms, TermSet

__all__ = [
    "Strategy",
    "StrategyOutput",
    "StrategyArgumentError",
    "STRATEGIES",
    "get_strategy",
    "list_strategies",
    "build_strategy",
    "strategy_config",
    "strategy_class_path",
    "strategy_name",
    "Contrastive",
    "contrastive_loss",
    "MIL",
    "mil_loss",
    "MILContrastive",
    "Supervised",
    "supervised_loss",
    "ContrastiveDP",
    "contrastive_dp_loss",
    "occluded_cells",
    "MaxMeanPath",
    "max_mean_path",
    "solve_max_mean_path",
    "numba_available",
    "path_rows",
    "HingeTerms",
    "TermSet",
    "BANDS",
    "mil_terms",
    "contrastive_terms",
    "contrastive_dp_terms",
    "supervised_terms",
]

STRATEGIES: Registry[type[Strategy]] = Registry(
    "strategy",
    {
        "mil": MIL,
        "contrastive": Contrastive,
        "mil_contrastive": MILContrastive,
        "contrastive_dp": ContrastiveDP,
        "supervised": Supervised,
    },
)


def list_strategies() -> list[str]:
    """Names accepted by :func:`get_strategy`."""
    return STRATEGIES.names()


def get_strategy(name: str, **kwargs: Any) -> Strategy:
    """Build a strategy by name, e.g. ``get_strategy("contrastive_dp", margin=0.3)``.

    Raises:
        ValueError: an unknown name, or an argument the strategy does not take (listing the valid ones).
    """
    cls = STRATEGIES.lookup(name)
    check_arguments(cls, kwargs, f"strategy {name!r}")
    return cls(**kwargs)


def strategy_class_path(cls: type) -> str:
    """``ssdm_lightning.strategies.NAME`` for this package's strategies, else the class's own module path."""
    return class_path(STRATEGIES, cls, __name__)


def strategy_name(strategy: Strategy | type[Strategy]) -> str:
    """The registry name of a strategy (``"contrastive_dp"``), else its class name."""
    return registered_name(STRATEGIES, strategy if isinstance(strategy, type) else type(strategy))


def strategy_config(strategy: Strategy) -> dict[str, Any]:
    """``{"class_path": ..., "init_args": {...}}`` of a strategy object: plain values that a checkpoint and a
    YAML hold and :func:`build_strategy` turns back into an equal strategy (each ``__init__`` argument is
    kept as an attribute of the same name)."""
    return object_config(strategy, STRATEGIES, __name__)


def build_strategy(value: Strategy | str | Mapping[str, Any]) -> Strategy:
    """A strategy from an object (returned as is), a registry name, or a ``class_path`` / ``init_args``
    mapping (:func:`strategy_config`'s form, as a checkpoint or a config holds it).

    Raises:
        ValueError: an unknown name or class, an argument the class does not take, or a bad value.
    """
    if isinstance(value, Strategy):
        return value
    if isinstance(value, str):
        return get_strategy(value)
    if not isinstance(value, Mapping) or "class_path" not in value:
        raise ValueError(
            f"a strategy is a name ({', '.join(list_strategies())}), a Strategy or a "
            f"{{class_path, init_args}} mapping, got {value!r}"
        )
    return build_from_config(value, Strategy, STRATEGIES, __name__, "strategy")
