"""One rule for the compiled path (``ssdm_lightning.accelerator``), used by the DP, the band maxima and the
pipeline: which backend a call takes, its errors, and numba's thread count following torch's."""

from __future__ import annotations

import pytest
import torch

from ssdm_lightning import accelerator
from ssdm_lightning.accelerator import check_backend, follow_torch_threads, numba_available, use_numba

CPU, CUDA = torch.device("cpu"), torch.device("cuda")


def test_backend_choice_rule():
    have = numba_available()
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
    follow_torch_threads()  # a no-op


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
