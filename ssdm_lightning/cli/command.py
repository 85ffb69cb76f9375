"""The ``ssdm`` command: LightningCLI with ``fit``, ``validate``, ``test`` and ``predict``.

Short forms (``--model NAME``, ``--strategy NAME``, ``--data NAME``) are translated before LightningCLI
parses: see :mod:`ssdm_lightning.cli.short_forms`.
"""

from __future__ import annotations

import logging
import os
import re
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import torch
from jsonargparse import dict_to_namespace
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI, SaveConfigCallback
from lightning.pytorch.utilities.exceptions import SIGTERMException

import datamodules
import zoo
from datamodules import DataError, DatasetNotFoundError, StereoDataModule
from datamodules.lightning_compat import CLIInternals
from ssdm_lightning.cli.config_files import resolve_config_args
from ssdm_lightning.cli.parser_errors import OneLineErrorParser, class_init_error, error_chain
from ssdm_lightning.cli.predict import add_predict_arguments, expand_pretrained, install_predict_writer
from ssdm_lightning.cli.short_forms import ShortFormError, check_paths, expand_short_forms
from ssdm_lightning.inference import MemoryLimitError, NotEnoughMemoryError
from ssdm_lightning.outputs.writers import OutputWriteError
from ssdm_lightning.strategies import StrategyArgumentError, list_strategies
from ssdm_lightning.system.hardware import retain_freed_memory
from ssdm_lightning.training import interrupts
from ssdm_lightning.training.callbacks import SimilarityMatrixLogger
from ssdm_lightning.training.checkpoint import (
    TEMP_SUFFIX,
    CheckpointError,
    CheckpointSaveError,
    SSDMCheckpoint,
    load_checkpoint,
)
from ssdm_lightning.training.comparison import WTAComparison
from ssdm_lightning.training.module import (
    ARCHITECTURE_KEYS,
    ConfigurationError,
    NonFiniteError,
    SSDMModule,
    configured_metric,
)
from ssdm_lightning.training.progress import LineProgress, LinesPerSecond, PrecisionCheck, RunInfo, is_terminal

__all__ = [
    "main",
    "console_main",
    "build_cli",
    "expand_short_forms",
    "SSDMCLI",
    "ShortFormError",
]

SUBCOMMANDS = ("fit", "validate", "test", "predict")
DEFAULT_RUNS = "runs"  # where the runs go unless --trainer.default_root_dir or a logger's save_dir says otherwise


def _plain(value):
    """An injected class as jsonargparse holds it (a Namespace with class_path / init_args) as a dict."""
    return value.as_dict() if hasattr(value, "as_dict") else value


def _strip_height(net, preset: str) -> int:
    """Training strips are as tall as the metric's receptive field (an unknown net or preset gets MC-CNN's 9
    here: the module refuses it, in one line, when it is built)."""
    try:
        with torch.device("meta"):  # the architecture only: no weights allocated, no random draws
            return zoo.build_metric(_plain(net), preset).receptive_field
    except (ValueError, TypeError):
        return 9


def _architecture(model) -> dict:
    """``net`` and ``preset`` of a model config as a checkpoint holds them (the net by its name where it is
    the preset's model, see ``zoo.metric_spec``), to compare with a checkpoint's."""
    net, preset = _plain(model.get("net")), model.get("preset")
    try:
        with torch.device("meta"):  # the architecture only: no weights allocated, no random draws
            net = zoo.metric_spec(configured_metric(net, preset, model.get("pretrained")))
    except (ValueError, TypeError):
        pass  # the module refuses it when it is built
    return {"net": net, "preset": preset}


# what a resumed fit continues besides the architecture: another value is another experiment
RESUME_KEYS = ("lr", "strategy", "lr_drop_at", "lr_drop_factor", "pretrained")


def _comparable(key: str, value):
    """A training setting in one form for both sides: a strategy as its full ``class_path`` / ``init_args``."""
    if key != "strategy":
        return value
    from ssdm_lightning.strategies import build_strategy, strategy_config

    try:
        return strategy_config(build_strategy(_plain(value)))
    except (ValueError, TypeError):
        return value


def _training_settings(model) -> dict:
    """The command's values of :data:`RESUME_KEYS` (those it holds)."""
    return {key: _comparable(key, _plain(model.get(key))) for key in RESUME_KEYS if key in model}


NAMES_HELP = (
    "Short forms: --model NAME ({models}); --strategy NAME ({strategies}) is the learning method, not "
    "Lightning's distributed --trainer.strategy; --data NAME ({data}). A value ending in .yaml is a config file."
)


class LastCheckpointNotFoundError(FileNotFoundError):
    """``--ckpt_path last`` with no earlier run to resume."""


_VERSION = re.compile(r"^version_(\d+)$")
_STEP = re.compile(r"step(\d+)")


def _number(pattern: re.Pattern, name: str) -> int:
    match = pattern.search(name)
    return int(match.group(1)) if match else -1


def _newest_first(runs_root: Path, any_logger: bool = False) -> list[Path]:
    """The checkpoints of the runs under ``runs_root``, the newest run first; in a run ``last.ckpt`` first,
    then the periodic ones, the highest step first (temp files of unfinished writes are skipped).

    The newest run is the highest ``version_N`` (the logger numbers runs as they start), not the newest file
    time: ``cp -r`` of a run folder gives every copy a new time. ``any_logger`` (a run without a logger of its
    own: ``--trainer.logger false``) also looks one level down (``runs/ssdm/version_N``, the default logger's
    runs) and at ``<runs_root>/checkpoints``, where a run without a logger saves.
    """
    runs_root = Path(runs_root)
    folders = list(runs_root.glob("version_*"))
    if any_logger:
        folders += list(runs_root.glob("*/version_*")) + [runs_root]
    runs = []
    for run in folders:
        files = [p for p in (run / "checkpoints").glob("*.ckpt") if not p.name.startswith(".")]
        if files:
            files.sort(key=lambda p: (p.name == "last.ckpt", _number(_STEP, p.name), p.stat().st_mtime), reverse=True)
            runs.append(((_number(_VERSION, run.name), max(p.stat().st_mtime for p in files)), files))
    runs.sort(key=lambda item: item[0], reverse=True)
    return [path for _, files in runs for path in files]


def remove_stale_temp_files(folder: Path, older_than: float = 600.0) -> list[Path]:
    """Remove the temp files (``.<name>.*.tmp``) that killed saves left in ``folder``, those untouched for
    ``older_than`` seconds (a save in progress in another run is never that old); the paths removed."""
    import time

    removed = []
    for temp in Path(folder).glob(f".*{TEMP_SUFFIX}"):
        try:
            if time.time() - temp.stat().st_mtime > older_than:
                temp.unlink()
                removed.append(temp)
        except OSError:  # gone meanwhile, or not ours to remove
            continue
    return removed


def find_loadable_checkpoint(
    runs_root: str | Path, any_logger: bool = False
) -> tuple[Path, dict, list[tuple[Path, str]]]:
    """The newest checkpoint under ``runs_root`` that loads: ``(path, its dict, [(skipped path, why)])``.

    A kill can leave the newest run without a readable ``last.ckpt`` (an interrupted copy, a full disk);
    an older ``stepNNNNNN.ckpt`` of that run, or an earlier run's, is then the one to resume.

    Raises:
        LastCheckpointNotFoundError: naming the folder, when none loads.
    """
    skipped: list[tuple[Path, str]] = []
    for path in _newest_first(Path(runs_root), any_logger):
        try:
            return path, load_checkpoint(path), skipped
        except (CheckpointError, OSError) as error:
            skipped.append((path, str(error)))
    if skipped:
        raise LastCheckpointNotFoundError(
            f"--ckpt_path last: no checkpoint under {runs_root} loads ({len(skipped)} tried; the newest: {skipped[0][1]})"
        )
    raise LastCheckpointNotFoundError(f"--ckpt_path last: no run under {runs_root} has a checkpoint")


class RunConfigSaver(SaveConfigCallback):
    """Saves the run's config; without a logger (no run folder of its own) as ``config-2.yaml``,
    ``config-3.yaml``... beside earlier ones instead of refusing to start."""

    def setup(self, trainer, pl_module, stage: str) -> None:
        # the module's own checks first: a configuration it refuses leaves no run folder behind
        check = getattr(pl_module, "check_setup", None)
        if callable(check):
            check(stage)
        if trainer.logger is None:
            folder = Path(trainer.log_dir or trainer.default_root_dir)
            name, k = self.config_filename, 1
            while (folder / name).exists():
                k += 1
                name = f"config-{k}.yaml"
            self.config_filename = name
        super().setup(trainer, pl_module, stage)


def _logger_init_args(trainer):
    """The ``init_args`` of the trainer config's logger (a namespace), or None where the logger is off or a flag."""
    logger = trainer.get("logger")
    return logger.get("init_args") if hasattr(logger, "get") else None


class SSDMCLI(CLIInternals, LightningCLI):
    """LightningCLI with ssdm's run folders, checkpoints and short forms.

    ``--ckpt_path last`` means the ``last.ckpt`` of the newest earlier run (each run has its own folder, so
    Lightning's own "last" would look in the new, empty one); the resumed run logs into a new folder.
    """

    def parse_arguments(self, parser: LightningArgumentParser, args) -> None:
        # main() passes sys.argv, translated, as args: Lightning's warning about both being given is moot
        self.config = parser.parse_args(args)
        self.follow_default_root_dir()
        self.resolve_ckpt_path()

    def follow_default_root_dir(self) -> None:
        """``--trainer.default_root_dir DIR`` puts the runs under DIR: the logger's default folder (``runs``) follows
        it. (Lightning's own default_root_dir only applies where no logger names a folder, and ssdm's logger names
        ``runs``, so DIR was silently ignored.) A logger's ``save_dir`` the user gave stays theirs."""
        config = self.config[self.config.subcommand] if self.config.get("subcommand") else self.config
        trainer = config.get("trainer") or {}
        root = trainer.get("default_root_dir")
        init_args = _logger_init_args(trainer)
        if root and init_args is not None and init_args.get("save_dir") == DEFAULT_RUNS:
            init_args["save_dir"] = str(root)

    def _runs_root(self, config) -> Path:
        """Where this configuration's runs live (the logger's save_dir/name, else default_root_dir)."""
        trainer = config.get("trainer") or {}
        init_args = _logger_init_args(trainer)
        if init_args is not None and init_args.get("save_dir"):
            return Path(init_args.get("save_dir")) / (init_args.get("name") or "lightning_logs")
        return Path(trainer.get("default_root_dir") or DEFAULT_RUNS)

    def resolve_ckpt_path(self) -> None:
        """``--ckpt_path last`` becomes the newest run's ``last.ckpt``; from a checkpoint only the architecture
        (``net``, ``preset``) is taken, so that ``--model.pipeline`` and the like keep the user's values
        (Lightning's own version replaced every model argument with the checkpoint's)."""
        if not self.config.get("subcommand"):
            return
        config = self.config[self.config.subcommand]
        ckpt_path = config.get("ckpt_path")
        if ckpt_path == "last":
            trainer = config.get("trainer") or {}
            logger = trainer.get("logger") if hasattr(trainer, "get") else None
            path, saved, skipped = find_loadable_checkpoint(self._runs_root(config), any_logger=logger in (False, None))
            config["ckpt_path"] = ckpt_path = str(path)
            run = path.parent.parent.name if path.parent.name == "checkpoints" else path.parent.name
            which = f"{ckpt_path} (run {run}, step {saved.get('global_step', '?')})"
            if skipped:
                print(
                    f"[ssdm] --ckpt_path last: {skipped[0][0]} does not load; using {which}, the newest "
                    f"checkpoint that does ({len(skipped)} skipped)"
                )
            else:
                print(f"[ssdm] --ckpt_path last: {which}")
            hp = saved.get("hyper_parameters", {})
            ours = _architecture(config["model"])
            other = [k for k in ARCHITECTURE_KEYS if k in hp and ours[k] != hp[k]]
            if self.config.subcommand == "fit":  # a resume continues that run: its training settings too
                ours.update(_training_settings(config["model"]))
                other += [k for k in RESUME_KEYS if k in hp and k in ours and _comparable(k, hp[k]) != ours[k]]
            if other:
                # "last" means the newest run; when that is another experiment, resuming it under this
                # run's arguments would be a surprise: the user names it
                raise ConfigurationError(
                    f"--ckpt_path last: the newest checkpoint {ckpt_path} is "
                    + ", ".join(f"{k}={_comparable(k, hp[k])!r}" for k in other)
                    + ", this run has "
                    + ", ".join(f"{k}={ours[k]!r}" for k in other)
                    + "; pass its path to --ckpt_path to use it anyway"
                )
            if self.config.subcommand == "fit":
                removed = remove_stale_temp_files(path.parent)
                if removed:
                    print(f"[ssdm] removed {len(removed)} temp file(s) of interrupted saves from {path.parent}")
            return
        if not ckpt_path or not Path(ckpt_path).is_file():
            return
        saved = load_checkpoint(ckpt_path).get("hyper_parameters", {})
        ours = _architecture(config["model"])
        for key in ARCHITECTURE_KEYS:
            if key in saved and ours[key] != saved[key]:
                print(f"[ssdm] {ckpt_path} holds model.{key}={saved[key]!r}; using it instead of {ours[key]!r}")
                value = saved[key]
                config["model"][key] = dict_to_namespace(value) if isinstance(value, dict) else value

    def filter_trainer_callbacks(self, config: dict, callbacks: list) -> list:
        # --trainer.enable_checkpointing false: Lightning refuses a ModelCheckpoint among the callbacks
        if config.get("enable_checkpointing") is False:
            return [c for c in callbacks if not isinstance(c, ModelCheckpoint)]
        return callbacks

    def _check_before_run(self, stage: str) -> None:
        """The datamodule's checks (files, headers, settings) and the module's, before Lightning runs: it makes
        the logger's run folder before it calls ``datamodule.setup``, so a refused input would leave one."""
        self.datamodule.setup(stage)
        self.model.check_setup(stage, self.datamodule)

    def before_fit(self) -> None:
        self._check_before_run("fit")

    def before_validate(self) -> None:
        self._check_before_run("validate")

    def before_test(self) -> None:
        self._check_before_run("test")

    def before_predict(self) -> None:
        self._check_before_run("predict")
        install_predict_writer(
            self
        )  # refuses an untrained network, an existing output and names that cannot fill the layout

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_lightning_class_args(SSDMCheckpoint, "checkpoint")
        # the paper's figure in TensorBoard: one line's similarity matrix with its DP path, every N steps
        parser.add_lightning_class_args(SimilarityMatrixLogger, "similarity_logger")
        parser.set_defaults(
            {
                "checkpoint.save_last": True,
                "checkpoint.filename": "step{step:06d}",
                "checkpoint.auto_insert_metric_name": False,
                "checkpoint.every_n_train_steps": 100,
            }
        )
        add_predict_arguments(parser)  # what `ssdm predict` writes (other subcommands ignore these)
        parser.link_arguments(("model.net", "model.preset"), "data.init_args.strip_height", compute_fn=_strip_height)
        parser.description = NAMES_HELP.format(
            models=", ".join(zoo.list_models()),
            strategies=", ".join(list_strategies()),
            data=", ".join(datamodules.list_datamodules()),
        )


# the user's input is at fault: one line naming it, exit status 1, no traceback (SSDM_DEBUG=1 shows it)
USER_ERRORS = (
    ConfigurationError,
    DatasetNotFoundError,
    LastCheckpointNotFoundError,
    DataError,
    CheckpointError,
    NonFiniteError,
    FileExistsError,
    StrategyArgumentError,
    NotEnoughMemoryError,
    MemoryLimitError,
    OutputWriteError,
    CheckpointSaveError,
)


class _DropLightningAdverts(logging.Filter):
    """Lightning's "💡 Tip: ... try installing litlogger" line, printed by every Trainer: not ssdm's advice."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("💡 Tip")


def quiet_lightning() -> None:
    """Keep the ``ssdm`` command's stderr to what a user can act on: Lightning's litlogger advert and the
    deprecation its own ``_pytree`` helper trips on newer torch (``LeafSpec``) are not shown."""
    logger = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    if not any(isinstance(f, _DropLightningAdverts) for f in logger.filters):
        logger.addFilter(_DropLightningAdverts())
    warnings.filterwarnings("ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated")


def build_cli(argv: Sequence[str], run: bool = True) -> SSDMCLI:
    """The CLI on already translated arguments (``run=False`` instantiates without running a subcommand)."""
    retain_freed_memory()  # every subcommand allocates the same large tensors again and again
    quiet_lightning()
    return SSDMCLI(
        SSDMModule,
        StereoDataModule,
        subclass_mode_data=True,
        seed_everything_default=0,
        save_config_callback=RunConfigSaver,
        trainer_defaults={
            "default_root_dir": DEFAULT_RUNS,
            "logger": {
                "class_path": "lightning.pytorch.loggers.TensorBoardLogger",
                "init_args": {"save_dir": DEFAULT_RUNS, "name": "ssdm"},
            },
            "callbacks": [RunInfo(), LinesPerSecond(), WTAComparison(), PrecisionCheck(), LineProgress()],
            # piped to a file or CI: one line per 50 steps (LineProgress) instead of carriage-return bars
            "enable_progress_bar": is_terminal(),
        },
        args=list(argv),
        run=run,
        parser_class=OneLineErrorParser,
    )


def version_line() -> str:
    """``ssdm 0.1.0 (torch 2.13.0+cpu, lightning 2.6.6, Python 3.12.3)``: what a bug report needs first."""
    import platform

    import lightning
    import torch

    from ssdm_lightning import __version__

    return f"ssdm {__version__} (torch {torch.__version__}, lightning {lightning.__version__}, Python {platform.python_version()})"


def main(args: Sequence[str] | None = None) -> SSDMCLI | None:
    """Run the ``ssdm`` command on ``args`` (default: ``sys.argv[1:]``); returns the finished CLI (None for
    ``ssdm export``, see :mod:`ssdm_lightning.outputs.export`).

    Raises:
        SystemExit: 2 for a bad argument, 1 for a user error (one line ``ssdm: error: ...`` on stderr).
    """
    argv = list(sys.argv[1:] if args is None else args)
    if argv in (["--version"], ["-V"]):
        print(version_line())
        return None
    if argv[:1] == ["export"]:  # not a Lightning subcommand: the metric's tower to ONNX / TorchScript
        from ssdm_lightning.outputs.export import main as export_main

        export_main(argv[1:])
        return None
    try:
        argv = resolve_config_args(argv)  # `--config demo`: the shipped configs/demo.yaml, from any folder
        check_paths(argv)
        argv = expand_pretrained(expand_short_forms(argv))
    except ShortFormError as err:
        print(f"ssdm: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    try:
        return build_cli(argv)
    except Exception as err:
        user_error = _user_error(err)
        init_error = class_init_error(err) if user_error is None else None
        if user_error is None and init_error is None:
            init_error = _trainer_error(err)
        if (user_error is None and init_error is None) or os.environ.get("SSDM_DEBUG"):
            raise
        if init_error is not None:  # an injected class refused one of its arguments
            print(f"ssdm: error: {init_error}", file=sys.stderr)
            raise SystemExit(1) from None
        # jsonargparse builds the strategy before the module: its errors get the key they belong to here
        where = "model.strategy: " if isinstance(user_error, StrategyArgumentError) else ""
        print(f"ssdm: error: {where}{_one_line(user_error)}", file=sys.stderr)
        raise SystemExit(1) from None


def _trainer_error(error: BaseException) -> str | None:
    """A Trainer setting that Lightning refuses (``--trainer.devices 0``, ``--trainer.max_steps -5``, a GPU
    asked for where there is none, ``val_check_interval`` beyond an epoch) as one line, or None."""
    from lightning.fabric.utilities.exceptions import MisconfigurationException

    for link in error_chain(error):
        message = _one_line(link)
        if isinstance(link, MisconfigurationException):
            if "No supported gpu backend" in message or "GPUAccelerator can not run" in message:
                message += " (no CUDA GPU is visible here: --trainer.accelerator cpu, or auto)"
            return f"--trainer: {message}"
        if isinstance(link, ValueError) and "`val_check_interval`" in message:
            return f"--trainer.val_check_interval: {message.strip()}"
    return None


def _user_error(error: BaseException | None) -> BaseException | None:
    """The user error behind ``error``: itself, or the one it was raised from (jsonargparse re-raises an
    error of a class's ``__init__`` inside its own "Does not validate against any of the Union subtypes")."""
    return next((link for link in error_chain(error) if isinstance(link, USER_ERRORS)), None)


def _one_line(error: BaseException) -> str:
    """The message of ``error`` on one line (some name a layout on the following lines: kept, joined)."""
    return " ".join(line.strip() for line in str(error).splitlines() if line.strip()) or type(error).__name__


def _report_stop(stop: interrupts.StopRequested) -> int:
    """The one line of a run stopped on a signal at a step boundary (its step and checkpoint), and its status."""
    print(f"ssdm: {stop}", file=sys.stderr)
    return interrupts.EXIT_STATUS.get(stop.signum, 1)


def console_main() -> int:
    """The installed ``ssdm`` command: :func:`main` with exit statuses a script can trust.

    0 on success (nothing printed beyond the run's own lines), 1 for a user error, 2 for a bad argument,
    130 after Ctrl-C and 143 after SIGTERM (a fit saves ``last.ckpt`` at the step boundary first).
    """
    interrupts.install()
    try:
        main()
    except SystemExit as exit_:
        code = exit_.code
        if isinstance(exit_, SIGTERMException) or interrupts.received() is not None:
            # Lightning ends an interrupted run with exit(1) (Ctrl-C) or SIGTERMException (exit code None)
            stopped = interrupts.stop()
            if isinstance(exit_, SIGTERMException) and stopped is not None:
                return _report_stop(stopped)
            print(f"ssdm: interrupted ({'SIGTERM' if interrupts.exit_status() == 143 else 'Ctrl-C'})", file=sys.stderr)
            return interrupts.exit_status(143 if isinstance(exit_, SIGTERMException) else 1)
        if code is None or isinstance(code, int):
            return code or 0
        print(code, file=sys.stderr)  # a message given to exit()
        return 1
    except interrupts.StopRequested as stop:
        return _report_stop(stop)
    except KeyboardInterrupt:
        print("ssdm: interrupted", file=sys.stderr)
        return interrupts.exit_status(130)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(console_main())
