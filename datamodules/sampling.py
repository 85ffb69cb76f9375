"""The order in which training batches are served: resumable mid-epoch and sharded across processes."""

from __future__ import annotations

from collections.abc import Iterator

from torch.utils.data import DistributedSampler

__all__ = ["LineBatchSampler"]


class LineBatchSampler(DistributedSampler):
    """Yields ``(epoch, k)`` keys of the line-triplet batches this process trains on.

    A batch is a pure function of ``(seed, epoch, k)`` (see ``LineTripletDataset``), so serving keys instead
    of positions makes every batch independent of workers and restarts. Process ``rank`` of ``world_size``
    takes ``k = rank, rank + world_size, ...``: no batch is served twice in an epoch, and every process gets
    ``batches_per_epoch // world_size`` of them (the remainder is dropped, so that processes stay in step).

    It subclasses ``DistributedSampler`` only so that Lightning keeps it instead of wrapping it.

    Args:
        batches_per_epoch: global batches in an epoch.
        rank, world_size: this process and the number of processes.
    """

    def __init__(self, batches_per_epoch: int, rank: int = 0, world_size: int = 1) -> None:
        if world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(f"need 0 <= rank < world_size, got rank {rank}, world_size {world_size}")
        if batches_per_epoch < world_size:
            raise ValueError(
                f"batches_per_epoch {batches_per_epoch} is smaller than the number of processes {world_size}"
            )
        # no super().__init__: it would query torch.distributed; the attributes it sets are set here
        self.num_replicas = world_size
        self.rank = rank
        self.epoch = 0
        self.batches_per_epoch = batches_per_epoch
        self.num_samples = batches_per_epoch // world_size
        self.total_size = self.num_samples * world_size
        self.shuffle = False
        self.drop_last = True
        self.seed = 0
        self.start = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def resume_at(self, position: int) -> None:
        """Skip the first ``position`` batches of this process in the next pass (a mid-epoch resume)."""
        if not 0 <= position <= self.num_samples:
            raise ValueError(f"resume position {position} outside [0, {self.num_samples}]")
        self.start = position

    def __len__(self) -> int:
        # the whole epoch, also when resuming: Lightning counts the batches already done itself
        return self.num_samples

    def __iter__(self) -> Iterator[tuple[int, int]]:
        start, self.start = self.start, 0
        keys = range(self.rank, self.total_size, self.num_replicas)
        return iter([(self.epoch, k) for k in keys[start:]])
