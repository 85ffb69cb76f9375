"""Learning curves: WTA error against training wall time (and lines seen), for several training set-ups.

Each run trains from an experiment YAML (``ssdm fit``'s own objects, built by ``build_cli``) for a fixed
wall time, with validation off, and keeps a copy of the metric's weights every ``--every`` minutes of
training (snapshots are taken between steps; their own time is not counted). The snapshots are then scored
on the test sets with today's evaluation (WTA bad-3 %, non-occluded pixels, mean over images).

    SSDM_DATA_ROOT=../shared/data python benchmarks/learning_curves.py \\
        --run today:configs/experiments/kitti2012_contrastive_dp.yaml@/path/to/old/checkout \\
        --run blocks:configs/experiments/kitti2012_contrastive_dp.yaml \\
        --tests kitti2012 --minutes 16 --every 2 --out runs/curves/kitti2012

A run is ``LABEL:CONFIG[@CHECKOUT][+OVERRIDE...]``: ``@CHECKOUT`` trains with the code and the (relative)
config of another checkout (e.g. a worktree of an earlier commit, run in a subprocess with that checkout
first on ``sys.path``), and
each ``+key=value`` is passed to ``ssdm fit`` as ``--key value``. Runs go one after the other, each alone on
the machine. Writes ``curves.json`` and, with matplotlib installed, ``curves.png`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TRAIN_SNIPPET = """
import json, sys, time, torch
from pathlib import Path
import lightning as L
from ssdm_lightning.cli.command import build_cli

out, minutes, every = Path(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
argv = json.loads(sys.argv[4])


class Snapshots(L.Callback):
    def __init__(self):
        self.t0 = None; self.paused = 0.0; self.mark = every * 60; self.items = []; self.lines = 0

    def elapsed(self):
        return time.perf_counter() - self.t0 - self.paused

    def take(self, trainer, module):
        t = time.perf_counter()
        state = {k: v.detach().cpu().clone() for k, v in module.metric.state_dict().items()}
        self.items.append({"seconds": self.elapsed(), "step": trainer.global_step, "lines": self.lines, "state": state})
        self.paused += time.perf_counter() - t

    def on_train_start(self, trainer, module):
        self.t0 = time.perf_counter()
        self.take(trainer, module)

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
        groups = batch if isinstance(batch, (list, tuple)) else [batch]
        self.lines += sum(int(g["rows"].numel()) for g in groups)
        while self.elapsed() >= self.mark:
            self.take(trainer, module)
            self.mark += every * 60
        if self.elapsed() >= minutes * 60:
            trainer.should_stop = True


cli = build_cli(argv, run=False)  # no subcommand: the objects only
trainer = cli.trainer
trainer.callbacks[:] = [c for c in trainer.callbacks if type(c).__name__ not in ("WTAComparison",)]
snap = Snapshots()
trainer.callbacks.append(snap)
trainer.fit(cli.model, cli.datamodule)
if not snap.items or snap.items[-1]["step"] != trainer.global_step:
    snap.take(trainer, cli.model)
hp = dict(cli.model.hparams)
torch.save({"snapshots": snap.items, "net": hp["net"], "preset": hp["preset"], "argv": argv,
            "lines_per_batch": getattr(cli.datamodule, "lines_per_batch", None),
            "block_height": getattr(cli.datamodule, "block_height", 1),
            "precision": str(trainer.precision)}, out)
"""


def parse_run(spec: str) -> dict:
    label, _, rest = spec.partition(":")
    parts = rest.split("+")
    config, _, checkout = parts[0].partition("@")
    overrides = []
    for item in parts[1:]:
        key, _, value = item.partition("=")
        overrides += [f"--{key}", value]
    if checkout and not Path(config).is_absolute():
        config = str(Path(checkout) / config)  # another checkout's code trains with that checkout's config
    return {"label": label, "config": config, "checkout": checkout or str(REPO), "overrides": overrides}


def train(run: dict, data_root: str | None, minutes: float, every: float, out: Path) -> Path:
    argv = [
        "--config",
        str(Path(run["config"]).resolve()),
        *run["overrides"],
        "--trainer.max_time",
        f"00:00:{int(minutes) + 5:02d}:00",
        "--trainer.max_steps",
        "1000000",
        "--trainer.limit_val_batches",
        "0",
        "--trainer.num_sanity_val_steps",
        "0",
        "--trainer.enable_progress_bar",
        "false",
        "--trainer.logger",
        "false",
        "--checkpoint.every_n_train_steps",
        "100000000",
    ]  # no periodic save inside the timed steps
    if data_root and Path(run["config"]).parent.name == "experiments":
        from reproduce import row_root  # the data root of a mixture row, else its dataset's folder

        argv += ["--data.root", str(row_root(Path(run["config"]).stem, Path(data_root)))]
    path = out / f"{run['label']}.pt"
    env = dict(os.environ, PYTHONPATH=run["checkout"])
    cmd = [sys.executable, "-c", TRAIN_SNIPPET, str(path), str(minutes), str(every), json.dumps(argv)]
    print(f"[curves] {run['label']}: training {minutes:g} min with {run['checkout']}", flush=True)
    subprocess.run(cmd, check=True, env=env, cwd=out)
    return path


def evaluate(path: Path, tests: list[str], data_root: str | None) -> list[dict]:
    import torch
    from reproduce import test_set  # the test sets' datamodules and roots, as in the reproduction tables

    import zoo
    from ssdm_lightning.training.checkpoint import check_saved_classes
    from ssdm_lightning.training.comparison import evaluate_wta

    saved = torch.load(path, weights_only=True)  # the snapshots file this script wrote: no state_dict of its own
    check_saved_classes({"net": saved["net"]}, path)  # a saved class path is ssdm's own before any import
    metric = zoo.build_metric(saved["net"], preset=saved["preset"])  # a name or an injected net's config
    sets = {}
    for name in tests:
        module = test_set(name, Path(data_root), metric.receptive_field)
        if module is None:
            raise SystemExit(f"learning_curves.py: test set {name} is missing under {data_root}")
        sets[name] = module.test_dataloader()
    points = []
    for snap in saved["snapshots"]:
        metric.load_state_dict(snap["state"])
        with torch.inference_mode():
            errors = {name: evaluate_wta(metric, loader) for name, loader in sets.items()}
        points.append({"seconds": snap["seconds"], "step": snap["step"], "lines": snap["lines"], "wta": errors})
        print(
            f"  {path.stem}: {snap['seconds'] / 60:5.1f} min, step {snap['step']:5d}, lines {snap['lines']:7d}: "
            + ", ".join(f"{k} {v:.2f}" for k, v in errors.items()),
            flush=True,
        )
    return points


def plot(curves: dict, tests: list[str], out: Path, title: str | None = None) -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("[curves] matplotlib not installed: no plot (pip install matplotlib)")
        return None
    fig, axes = plt.subplots(len(tests), 2, figsize=(11, 3.6 * len(tests)), squeeze=False)
    for row, test in enumerate(tests):
        for col, (key, xlabel, scale) in enumerate(
            (("seconds", "training wall time (min)", 60.0), ("lines", "lines seen (thousands)", 1000.0))
        ):
            ax = axes[row][col]
            later = []
            for label, info in curves.items():
                points = info["points"][1:] if col == 1 else info["points"]  # no 0 on a log axis
                xs = [p[key] / scale for p in points]
                ys = [p["wta"][test] for p in points]
                later += [p["wta"][test] for p in info["points"][1:]]
                ax.plot(xs, ys, marker="o", label=label)
            if later:  # the untrained start (t = 0) would squash the curves
                ax.set_ylim(min(later) - 0.5, max(later) + 0.5)
            if col == 1:
                ax.set_xscale("log")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(f"WTA error {test} (%)")
            ax.grid(alpha=0.3)
            ax.legend()
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = out / "curves.png"
    fig.savefig(path, dpi=90)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", action="append", default=[], help="LABEL:CONFIG[@CHECKOUT][+key=value...]")
    parser.add_argument(
        "--tests", nargs="+", default=["kitti2012"], choices=["kitti2012", "kitti2015", "middlebury_v2", "motorcycle"]
    )
    parser.add_argument("--minutes", type=float, default=16)
    parser.add_argument("--every", type=float, default=2)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--evaluate-only", action="store_true", help="score the snapshots already in --out")
    parser.add_argument("--plot-only", action="store_true", help="redraw curves.png from --out/curves.json")
    parser.add_argument(
        "--legend",
        action="append",
        default=[],
        metavar="LABEL=TEXT",
        help="legend text of a run in the plot (default: its label)",
    )
    args = parser.parse_args()
    legends = dict(item.partition("=")[::2] for item in args.legend)
    if args.plot_only:
        saved = json.loads((args.out / "curves.json").read_text())
        curves = {legends.get(label, label): info for label, info in saved["curves"].items()}
        print(f"[curves] wrote {plot(curves, saved['tests'], args.out, saved['machine'])}")
        return
    if not args.run:
        parser.error("give at least one --run (or --plot-only)")
    data_root = os.environ.get("SSDM_DATA_ROOT")
    if not data_root:
        sys.exit("learning_curves: set SSDM_DATA_ROOT (the folder of the real datasets)")
    args.out.mkdir(parents=True, exist_ok=True)
    from ssdm_lightning.system.hardware import cpu_description

    curves = {}
    for spec in args.run:
        run = parse_run(spec)
        path = args.out / f"{run['label']}.pt"
        if not args.evaluate_only:
            if path.exists():
                sys.exit(f"learning_curves: {path} exists (an earlier run's snapshots); use another --out")
            start = time.time()
            train(run, data_root, args.minutes, args.every, args.out)
            print(f"[curves] {run['label']}: {(time.time() - start) / 60:.1f} min in all", flush=True)
        curves[run["label"]] = {"spec": spec, "points": evaluate(path, args.tests, data_root)}
    result = {
        "machine": cpu_description(),
        "python": platform.python_version(),
        "minutes": args.minutes,
        "every": args.every,
        "tests": args.tests,
        "curves": curves,
    }
    (args.out / "curves.json").write_text(json.dumps(result, indent=2))
    figure = plot(
        {legends.get(label, label): info for label, info in curves.items()}, args.tests, args.out, result["machine"]
    )
    print(f"[curves] wrote {args.out / 'curves.json'}" + (f" and {figure}" if figure else ""))


if __name__ == "__main__":
    main()
