"""Ctrl-C and SIGTERM: a training run finishes its step, saves ``last.ckpt`` and exits 130 / 143.

The ``ssdm`` command installs :func:`install`'s handlers. While a fit trains (:func:`defer` on, set by
:class:`~ssdm_lightning.training.checkpoint.SSDMCheckpoint`), the first signal is only noted: the step in progress
finishes (a signal in the middle of an optimizer step would save half-updated weights), the checkpoint
callback saves and raises :class:`StopRequested`. A second signal, or one outside training, raises
``KeyboardInterrupt`` at once.
"""

from __future__ import annotations

import signal

__all__ = [
    "StopRequested",
    "install",
    "defer",
    "received",
    "record_stop",
    "stop",
    "reset",
    "exit_status",
    "EXIT_STATUS",
]

# the shell's convention: 128 + the signal number
EXIT_STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}
_NAMES = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}

_state: dict = {"received": None, "deferred": False, "stop": None}


class StopRequested(Exception):
    """A run stopped on a signal at a step boundary (not a ``KeyboardInterrupt``: Lightning turns those into
    ``exit(1)``).

    Attributes:
        signum: the signal; step: the global step reached; checkpoint: the path saved, or None.
    """

    def __init__(self, signum: int, step: int, checkpoint: str | None) -> None:
        self.signum, self.step, self.checkpoint = signum, step, checkpoint
        saved = f"checkpoint saved: {checkpoint}" if checkpoint else "nothing to save before the first step"
        super().__init__(f"interrupted by {_NAMES.get(signum, signum)} at step {step}; {saved}")


def _handler(signum: int, frame) -> None:
    first = _state["received"] is None
    _state["received"] = signum
    if _state["deferred"] and first:
        return  # the training loop stops at the end of this step
    raise KeyboardInterrupt


def install() -> None:
    """Route SIGINT and SIGTERM through this module (the ``ssdm`` command does it once, at start)."""
    reset()
    for signum in EXIT_STATUS:
        signal.signal(signum, _handler)


def defer(on: bool) -> None:
    """While on, the first signal is noted, not raised (only where :func:`install` was called)."""
    _state["deferred"] = bool(on) and signal.getsignal(signal.SIGINT) is _handler


def received() -> int | None:
    """The signal noted since :func:`install` (or :func:`reset`), or None."""
    return _state["received"]


def record_stop(stop_: StopRequested) -> None:
    """Note where a run stopped when it is not :class:`StopRequested` that ends it (Lightning's own SIGTERM
    stop, between steps, raises its ``SIGTERMException``), so the command can report the step and checkpoint."""
    _state["stop"] = stop_


def stop() -> StopRequested | None:
    """The stop noted by :func:`record_stop` since :func:`install` (or :func:`reset`), or None."""
    return _state["stop"]


def reset() -> None:
    _state["received"] = None
    _state["deferred"] = False
    _state["stop"] = None


def exit_status(default: int = 1) -> int:
    """130 after Ctrl-C, 143 after SIGTERM, else ``default``."""
    signum = _state["received"]
    return EXIT_STATUS.get(signum, default) if signum is not None else default
