"""One rule for the compiled path (``ssdm_lightning.system.accelerator``), used by the DP, the band maxima and the
pipeline: which backend a call takes, its errors, and numba's thread count following torch's."""

from __future__ import annotations

import pytest
import torch

from ssdm_lightning.system import accelerator
from ssdm_lightning.system.accelerator import check_backend, follow_torch_threads, numba_available, use_numba

CPU, CUDA = torch.device("cpu"), torch.device("cuda")


def test_backend_choice_rule():
    have = numba_available()
    if have:
        assert use_numba(CPU, "numba") and use_numba(CUDA, "numba")  # asked for: always (CUDA inputs are copied)
    assert not use_numba(CPU, "torch") and not use_numba(CUDA, "torch")
    assert use_numba(CPU, "auto") == have
    assert not use_numba(CUDA, "auto")  # the pipeline keeps CUDA volumes on the GPU
    assert use_numba(CUDA, "auto", auto_on_cuda=True) == have  # the DP's sequential iterations do not


def test_unknown_backend_names_the_argument_and_the_valid_ones():
    with pytest.raises(ValueError, match="unknown SGM backend 'gpu'; valid: auto, torch, numba"):
        check_backend("gpu", "SGM backend")
    assert check_backend("torch") == "torch"


def test_numba_asked_for_without_numba_says_how_to_get_it(monkeypatch):
    monkeypatch.setattr(accelerator, "numba_module", lambda: None)
    with pytest.raises(ValueError, match=r"pip install 'ssdm\[fast\]'"):
        check_backend("numba")
    assert not accelerator.use_numba(CPU, "auto")
    with pytest.raises(ValueError, match=r"pip install 'ssdm\[fast\]'"):
        accelerator.use_numba(CPU, "numba")
    follow_torch_threads()  # a no-op


def test_every_compiled_path_falls_back_to_torch_without_numba(monkeypatch):
    # "auto" without numba is torch, for the band maxima, the DP and the pipeline's filters alike
    from ssdm_lightning.pipeline.refine import median_filter
    from ssdm_lightning.strategies._maxima import band_maxima
    from ssdm_lightning.strategies.dp import max_mean_path

    band = torch.randn(2, 7, 4, generator=torch.Generator().manual_seed(0))
    disp = torch.rand(1, 6, 5, generator=torch.Generator().manual_seed(1)) * 4
    expected = (
        band_maxima(band, backend="torch"),
        max_mean_path(band, backend="torch"),
        median_filter(disp, 5, backend="torch"),
    )
    monkeypatch.setattr(accelerator, "numba_module", lambda: None)
    got = (
        band_maxima(band, backend="auto"),
        max_mean_path(band, backend="auto"),
        median_filter(disp, 5, backend="auto"),
    )
    for want, have in zip(torch.utils._pytree.tree_leaves(expected), torch.utils._pytree.tree_leaves(got)):
        assert torch.equal(want, have)
    for run in (lambda: band_maxima(band, backend="numba"), lambda: median_filter(disp, 5, backend="numba")):
        with pytest.raises(ValueError, match=r"pip install 'ssdm\[fast\]'"):
            run()
    with pytest.raises(ValueError, match="unknown backend 'gpu'"):
        band_maxima(band, backend="gpu")


@pytest.mark.skipif(not numba_available(), reason="numba not installed (pip install 'ssdm[fast]')")
def test_numba_threads_follow_torch_and_torch_keeps_its_own():
    import numba

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        follow_torch_threads()
        assert numba.get_num_threads() == 1 and torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
        follow_torch_threads()
    assert numba.get_num_threads() == min(before, numba.config.NUMBA_NUM_THREADS)
