"""The package's layout: sub-packages by role, no import cycle, imports in one direction, the paths before
the sub-packages still import, and inference without the training stack."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("zoo", "datamodules", "ssdm_lightning")


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Every module of ours that ``name`` imports anywhere in its file (at the top, in a function, or for
    type checking only): the graph a cycle would show in."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            # `from package import module` names a module; `from module import name` the module itself
            targets = [f"{module}.{a.name}" if f"{module}.{a.name}" in modules else module for a in node.names]
        else:
            continue
        found.update(t for t in targets if t in modules and t != name)
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _without_package_inits(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """A package's ``__init__`` re-exporting its modules is not a cycle with them: its edges to its own
    sub-modules are dropped (a module importing the package's public names still counts)."""
    return {v: {w for w in ws if not w.startswith(v + ".")} for v, ws in graph.items()}


def test_no_module_imports_itself_back_through_others():
    cycles = _cycles(_without_package_inits(_graph()))
    assert cycles == [], "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_imports_go_one_way_zoo_and_datamodules_stand_alone():
    graph = _graph()
    wrong = [
        (v, w)
        for v, ws in graph.items()
        for w in ws
        if (v.startswith("zoo") and not w.startswith("zoo"))
        or (v.startswith("datamodules") and w.startswith("ssdm_lightning"))
    ]
    assert wrong == []


def test_ssdm_lightning_holds_sub_packages_by_role_and_no_loose_modules():
    package = ROOT / "ssdm_lightning"
    loose = sorted(p.name for p in package.glob("*.py") if p.name not in ("__init__.py", "_moved.py"))
    assert loose == []
    roles = {p.name for p in package.iterdir() if (p / "__init__.py").exists()}
    assert {"cli", "training", "inference", "evaluation", "outputs", "pipeline", "strategies", "system"} <= roles


@pytest.mark.parametrize(
    "old, new",
    [
        ("ssdm_lightning.module", "ssdm_lightning.training.module"),
        ("ssdm_lightning.checkpoint", "ssdm_lightning.training.checkpoint"),
        ("ssdm_lightning.callbacks", "ssdm_lightning.training.callbacks"),
        ("ssdm_lightning.writers", "ssdm_lightning.outputs.writers"),
        ("ssdm_lightning.metrics", "ssdm_lightning.evaluation.metrics"),
        ("ssdm_lightning.hardware", "ssdm_lightning.system.hardware"),
        ("ssdm_lightning.cli_predict", "ssdm_lightning.cli.predict"),
    ],
)
def test_the_paths_before_the_sub_packages_import_as_the_same_modules(old, new):
    import importlib

    assert importlib.import_module(old) is importlib.import_module(new)


def test_every_old_path_is_a_module_that_exists():
    import importlib

    from ssdm_lightning._moved import MOVED

    for old, new in MOVED.items():
        assert importlib.import_module(old).__name__ == new


def test_old_public_names_still_import():
    from ssdm_lightning.cli import console_main, main  # noqa: F401
    from ssdm_lightning.inference import PredictOptions, disparity, predict_pair  # noqa: F401
    from ssdm_lightning.module import SSDMModule, metric_from_checkpoint  # noqa: F401
    from ssdm_lightning.strategies import ContrastiveDP, StrategyOutput  # noqa: F401
    from ssdm_lightning.strategies.base import StrategyOutput as Base

    assert Base is StrategyOutput


@pytest.mark.integration
def test_reading_a_checkpoint_for_inference_does_not_import_the_training_stack(tmp_path):
    """``disparity(weights="run.ckpt")`` reads the file (weights only, class paths checked) and builds the metric
    without ssdm's LightningModule, its callbacks or its checkpoint writer."""
    import torch

    import zoo

    metric = zoo.build_metric("mccnn_fst", "kitti")
    state = {
        "state_dict": {f"metric.{k}": v for k, v in metric.state_dict().items()},
        "hyper_parameters": {"net": "mccnn_fst", "preset": "kitti", "_class_path": "ssdm_lightning.module.SSDMModule"},
    }
    torch.save(state, tmp_path / "run.ckpt")
    code = (
        "import sys, numpy as np\n"
        "from ssdm_lightning import disparity\n"
        "im = np.random.default_rng(0).uniform(0, 255, (24, 40)).astype(np.float32)\n"
        f"d = disparity(im, im, weights={str(tmp_path / 'run.ckpt')!r}, pipeline=None, max_disparity=4)\n"
        "print(d.shape, sorted(m for m in sys.modules if m.startswith('ssdm_lightning.training')))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "(24, 40) []", done.stdout


@pytest.mark.integration
def test_a_disparity_call_imports_no_lightning():
    """``disparity()`` reads and normalises its pair through ``datamodules`` (whose package loads its names on
    first use) without importing Lightning or torchmetrics: 2-3 s of a first call on a 2-core CPU (numba itself imports scipy)."""
    code = (
        "import sys, numpy as np\n"
        "from ssdm_lightning.inference import disparity\n"
        "im = np.random.default_rng(0).uniform(0, 255, (24, 40)).astype(np.float32)\n"
        "d = disparity(im, np.roll(im, -2, axis=1), weights='ad', pipeline='kitti2015', max_disparity=4, device='cpu')\n"
        "print(d.shape, sorted(m for m in ('lightning', 'torchmetrics') if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "(24, 40) []", done.stdout
