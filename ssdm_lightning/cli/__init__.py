"""The ``ssdm`` command: :mod:`.command` (LightningCLI with ssdm's subcommands, exit statuses, ``--version``),
:mod:`.predict` (``ssdm predict``'s options and checks), :mod:`.short_forms` (``--model mccnn_fst`` and the
other short forms), :mod:`.parser_errors` (jsonargparse's errors as one line) and :mod:`.config_files` (the
shipped configs found by name: ``--config demo``). ``ssdm export`` lives in :mod:`ssdm_lightning.outputs.export`.
"""

from __future__ import annotations

from typing import Any

__all__ = ["console_main", "main"]


def __getattr__(name: str) -> Any:  # lazily: importing a helper of the command does not build the command
    if name in __all__:
        from . import command

        return getattr(command, name)
    raise AttributeError(f"module 'ssdm_lightning.cli' has no attribute {name!r}")
