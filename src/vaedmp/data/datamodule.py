"""Subsequences of length ``l_sub`` (sec. II-D), train/validation splits and fast Batch loaders.

The paper cuts every demonstration of T steps into overlapping subsequences of ``l_sub`` steps
"to increase the batch size and shorten the sequence" (sec. II-D). :class:`SubsequenceIndex` holds
the (demonstration, t0) pairs, :class:`SubsequenceDataset` slices pre-built tensors into
:class:`~vaedmp.data.batch.Batch` objects, and :class:`BatchLoader` shuffles the indices (seeded
per epoch) without any per-item collation (DataLoader collation dominated the step time of these
small models: measured ~0.3 ms a step).

:class:`MotionDataModule` loads a source, splits it by demonstration (stratified by movement type,
at least one training demonstration per type) or by time (training subsequences from the first
part of every demonstration, validation ones from the rest), and normalises everything with the
*training* statistics. A split by time holds out the later steps as the subsequences to fit, not
as unseen data: a batch still carries its whole demonstration (``demo``, which MLP_w reads, eq. 22)
and its last frame as the goal, in training as at generation. Its validation error measures how
well the latent dynamics fit the later steps of a demonstration the model is given; for error on
unseen demonstrations use ``split: demo`` or ``leave_one_out``. It has the method names of a LightningDataModule (``setup``,
``train_dataloader``, ``val_dataloader``) without importing Lightning.

Shapes: N demonstrations, M subsequences, B batch, L = l_sub, T steps, D joints.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from vaedmp.data.batch import Batch
from vaedmp.data.demos import Demonstrations
from vaedmp.errors import ConfigError, DataError, VaedmpError

log = logging.getLogger(__name__)

Split = Literal["demo", "time", "leave_one_out"]
SPLITS = ("demo", "time", "leave_one_out")


# ---------------------------------------------------------------------------------- index
def subsequence_count(n_steps: int, l_sub: int, stride: int = 1) -> int:
    """Number of subsequences of length ``l_sub`` with ``stride`` in ``n_steps`` steps.

    floor((T - l_sub) / stride) + 1, or 0 when T < l_sub.
    """
    if n_steps < l_sub:
        return 0
    return (n_steps - l_sub) // stride + 1


@dataclass(frozen=True)
class SubsequenceIndex:
    """The (demonstration, t0) pairs of all subsequences.

    Attributes:
        demo: (M,) int64 index of the demonstration (into the full data set).
        t0: (M,) int64 absolute first step of each subsequence.
        l_sub: subsequence length L.
    """

    demo: np.ndarray
    t0: np.ndarray
    l_sub: int

    @classmethod
    def build(
        cls,
        demos: np.ndarray | list[int],
        l_sub: int,
        stride: int = 1,
        t_begin: int = 0,
        t_end: int | None = None,
        n_steps: int | None = None,
    ) -> SubsequenceIndex:
        """All windows [t0, t0 + l_sub) inside [t_begin, t_end) of each demonstration in ``demos``.

        t0 = t_begin, t_begin + stride, ...; ordered by demonstration, then t0.
        """
        if l_sub < 1:
            raise ConfigError("data.l_sub", l_sub, "an integer >= 1")
        if stride < 1:
            raise ConfigError("data.stride", stride, "an integer >= 1")
        if t_end is None:
            if n_steps is None:
                raise ValueError("give t_end or n_steps")
            t_end = n_steps
        count = subsequence_count(t_end - t_begin, l_sub, stride)
        starts = t_begin + stride * np.arange(count, dtype=np.int64)
        demo_ids = np.asarray(demos, dtype=np.int64)
        return cls(
            demo=np.repeat(demo_ids, count),
            t0=np.tile(starts, len(demo_ids)),
            l_sub=int(l_sub),
        )

    def __len__(self) -> int:
        return len(self.demo)


class SubsequenceDataset:
    """Subsequences of pre-built tensors, sliced into Batch objects.

    Args:
        values: (N, T, D) normalised demonstrations (all of the data set).
        labels: (N,) int64 movement-type index of each demonstration.
        index: which (demonstration, t0) pairs this set holds.
    """

    def __init__(self, values: Tensor, labels: Tensor, index: SubsequenceIndex):
        self.values = values  # (N, T, D)
        self.labels = labels  # (N,)
        self.index = index
        self._demo = torch.as_tensor(index.demo, dtype=torch.long)  # (M,)
        self._t0 = torch.as_tensor(index.t0, dtype=torch.long)  # (M,)
        self._offsets = torch.arange(index.l_sub, dtype=torch.long)  # (L,)

    def __len__(self) -> int:
        return len(self.index)

    @property
    def l_sub(self) -> int:
        """L, the subsequence length."""
        return self.index.l_sub

    def batch(self, items: Tensor | np.ndarray | list[int]) -> Batch:
        """The Batch of the subsequences at positions ``items`` (B,)."""
        items = torch.as_tensor(items, dtype=torch.long)
        d = self._demo[items]  # (B,)
        t = self._t0[items, None] + self._offsets  # (B, L)
        demo = self.values[d]  # (B, T, D)
        x = demo.gather(1, t[:, :, None].expand(-1, -1, demo.shape[2]))  # (B, L, D)
        return Batch(
            x=x,
            t=t,
            x_start=demo[:, 0],
            x_goal=demo[:, -1],
            demo=demo,
            demo_index=d,
            label=self.labels[d],
        )

    def __getitem__(self, i: int) -> Batch:
        """A Batch of one subsequence (B = 1)."""
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        return self.batch([i % len(self)])


class EpochSampler:
    """Holds the epoch number; Lightning calls ``set_epoch`` on a loader's ``sampler``."""

    def __init__(self) -> None:
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Set the epoch whose shuffled order the loader yields next."""
        self.epoch = int(epoch)


class BatchLoader:
    """An iterable of Batch objects with ``__len__`` (all Lightning needs from a loader).

    Shuffling uses a generator seeded with (seed, epoch), so an epoch's order does not depend on
    what ran before it: a resumed run sees the same batches as an uninterrupted one.
    """

    def __init__(
        self,
        dataset: SubsequenceDataset,
        batch_size: int,
        *,
        shuffle: bool = False,
        seed: int = 0,
        drop_last: bool = False,
    ):
        if batch_size < 1:
            raise ConfigError("data.batch_size", batch_size, "an integer >= 1")
        self.dataset = dataset
        self.batch_size = int(batch_size)
        self.shuffle = shuffle
        self.seed = int(seed)
        self.drop_last = drop_last
        self.sampler = EpochSampler()
        self.batch_sampler = None  # Lightning looks for it next to ``sampler``

    def __len__(self) -> int:
        n = len(self.dataset)
        return n // self.batch_size if self.drop_last else math.ceil(n / self.batch_size)

    def order(self, epoch: int) -> Tensor:
        """(M,) the item order of ``epoch``."""
        n = len(self.dataset)
        if not self.shuffle:
            return torch.arange(n)
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
        return torch.randperm(n, generator=g)

    def __iter__(self) -> Iterator[Batch]:
        order = self.order(self.sampler.epoch)
        for k in range(len(self)):
            yield self.dataset.batch(order[k * self.batch_size : (k + 1) * self.batch_size])


# ---------------------------------------------------------------------------------- splits
def split_by_demo(
    labels: list[str], val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Stratified, seeded split of N demonstrations -> (train, val) sorted index arrays.

    Each movement type keeps at least one training demonstration; of a type with n_c
    demonstrations round(val_fraction * n_c) (at most n_c - 1) go to validation. When that leaves
    validation empty although ``val_fraction > 0``, one demonstration of the largest type with
    two or more goes there.
    """
    rng = np.random.default_rng(seed)
    labels_arr = np.asarray(labels)
    train, val = [], []
    counts = {}
    for c in sorted(set(labels)):
        idx = np.flatnonzero(labels_arr == c)
        idx = idx[rng.permutation(len(idx))]
        counts[c] = idx
        n_val = min(len(idx) - 1, int(round(val_fraction * len(idx))))
        val.extend(idx[:n_val].tolist())
        train.extend(idx[n_val:].tolist())
    if val_fraction > 0 and not val:
        big = max(counts, key=lambda c: (len(counts[c]), c))
        if len(counts[big]) >= 2:
            moved = int(counts[big][0])
            train.remove(moved)
            val.append(moved)
    return np.array(sorted(train), dtype=np.int64), np.array(sorted(val), dtype=np.int64)


def split_leave_one_out(labels: list[str], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """One demonstration of every movement type with two or more held out (seeded choice).

    Generalisation to an unseen demonstration of a known movement type. Returns (train, val)
    sorted index arrays.
    """
    rng = np.random.default_rng(seed)
    labels_arr = np.asarray(labels)
    val = []
    for c in sorted(set(labels)):
        idx = np.flatnonzero(labels_arr == c)
        if len(idx) >= 2:
            val.append(int(idx[rng.integers(len(idx))]))
    train = sorted(set(range(len(labels))) - set(val))
    return np.array(train, dtype=np.int64), np.array(sorted(val), dtype=np.int64)


def time_cut(n_steps: int, l_sub: int, val_fraction: float) -> int:
    """The first validation step T_cut of a split by time.

    Training windows lie in [0, T_cut), validation windows in [T_cut, T); both parts must hold
    at least one window of l_sub steps.
    """
    t_cut = int(round(n_steps * (1.0 - val_fraction)))
    if t_cut < l_sub or n_steps - t_cut < l_sub:
        raise DataError(
            f"a split by time with val_fraction={val_fraction} cuts T={n_steps} steps at step "
            f"{t_cut}: both parts need at least l_sub={l_sub} steps; lower l_sub or use split='demo'"
        )
    return t_cut


# ---------------------------------------------------------------------------------- module
class MotionDataModule:
    """Demonstrations -> normalised subsequence loaders for training and validation.

    Args:
        source: ``"deepmimic"``, ``"kuka"`` or a file path (see ``data.sources``); ignored when
            ``demos`` is given.
        n_steps: T, steps every demonstration is resampled to (None: the source's own).
        l_sub: subsequence length L (sec. II-D).
        stride: steps between the starts of two subsequences.
        batch_size: B.
        split: ``"demo"`` (whole demonstrations held out, stratified by label),
            ``"leave_one_out"`` (one demonstration of each movement type held out; ignores
            ``val_fraction``) or ``"time"``
            (the last ``val_fraction`` of every demonstration held out; see the module).
            A demonstration split logs a warning when no type has two demonstrations to
            hold one out.
        val_fraction: share of demonstrations (or steps) for validation; 0 disables validation.
        seed: seed of the split and of the per-epoch shuffling.
        options: extra keyword options of the source loader (e.g. ``classes``).
        demos: an already loaded data set (tests, notebooks); then ``source`` is only a name.

    After :meth:`setup`: ``demos`` (all, with the training statistics), ``demos_train``,
    ``demos_val``, ``train_set``, ``val_set``, ``stats`` (mean, scale) and ``train_index`` /
    ``val_index`` (demonstration indices).
    """

    def __init__(
        self,
        source: str = "deepmimic",
        n_steps: int | None = 70,
        l_sub: int = 10,
        stride: int = 1,
        batch_size: int = 64,
        split: Split = "demo",
        val_fraction: float = 0.2,
        seed: int = 0,
        options: Mapping[str, Any] | None = None,
        demos: Demonstrations | None = None,
    ):
        if split not in SPLITS:
            raise ConfigError("data.split", split, "'demo', 'time' or 'leave_one_out'")
        if not 0.0 <= float(val_fraction) < 1.0:
            raise ConfigError("data.val_fraction", val_fraction, "a number in [0, 1)")
        if int(l_sub) < 1:
            raise ConfigError("data.l_sub", l_sub, "an integer >= 1")
        if int(stride) < 1:
            raise ConfigError("data.stride", stride, "an integer >= 1")
        if int(batch_size) < 1:
            raise ConfigError("data.batch_size", batch_size, "an integer >= 1")
        self.source = source
        self.n_steps_requested = n_steps
        self.l_sub = int(l_sub)
        self.stride = int(stride)
        self.batch_size = int(batch_size)
        self.split = split
        self.val_fraction = float(val_fraction)
        self.seed = int(seed)
        self.options = dict(options or {})
        self._given = demos
        self._ready = False

    # ------------------------------------------------------------------ loading
    def _load(self) -> Demonstrations:
        if self._given is not None:
            return self._given
        from vaedmp.data.sources import load_demonstrations

        return load_demonstrations(self.source, n_steps=self.n_steps_requested, **self.options)

    def setup(self, stage: str | None = None) -> MotionDataModule:
        """Load, split and normalise (idempotent). Returns self."""
        if self._ready:
            return self
        raw = self._load()
        n, t, _ = raw.values.shape
        if t < self.l_sub:
            raise DataError(
                f"demonstrations have T={t} steps, fewer than the subsequence length "
                f"l_sub={self.l_sub}; lower data.l_sub or raise data.n_steps",
                raw.name,
            )
        if self.split in ("demo", "leave_one_out"):
            if self.split == "demo":
                train_idx, val_idx = split_by_demo(raw.labels, self.val_fraction, self.seed)
            else:
                train_idx, val_idx = split_leave_one_out(raw.labels, self.seed)
            t_cut = t
            train_frames = raw.values[train_idx]  # (N_train, T, D)
            wanted = self.split == "leave_one_out" or self.val_fraction > 0
            if wanted and not len(val_idx):
                log.warning(
                    "data: no validation split (split %s): every movement type of %s has one "
                    "demonstration, which it keeps for training; label the demonstrations by "
                    "movement type (data option labels) or use split: time",
                    self.split,
                    raw.name,
                )
        else:
            train_idx = val_idx = np.arange(n, dtype=np.int64)
            t_cut = time_cut(t, self.l_sub, self.val_fraction) if self.val_fraction > 0 else t
            if self.val_fraction == 0:
                val_idx = np.zeros(0, dtype=np.int64)
            train_frames = raw.values[:, :t_cut]  # (N, T_cut, D)
        mean = train_frames.reshape(-1, raw.n_dims).mean(0)  # (D,)
        scale = np.asarray(raw.scale, dtype=np.float64)
        self.stats = (mean, scale)
        self.demos = raw.with_statistics(mean, scale)
        self.train_index, self.val_index = train_idx, val_idx
        self.t_cut = t_cut
        self.demos_train = self.demos.subset(train_idx)
        self.demos_val = self.demos.subset(val_idx) if len(val_idx) else None

        values = torch.as_tensor(self.demos.normalised(), dtype=torch.float32)  # (N, T, D)
        labels = torch.as_tensor(self.demos.label_index, dtype=torch.long)  # (N,)
        self.values = values
        self.train_set = SubsequenceDataset(
            values, labels, SubsequenceIndex.build(train_idx, self.l_sub, self.stride, 0, t_cut)
        )
        if len(val_idx):
            t_begin = t_cut if self.split == "time" else 0
            self.val_set = SubsequenceDataset(
                values, labels, SubsequenceIndex.build(val_idx, self.l_sub, self.stride, t_begin, t)
            )
        else:
            self.val_set = None
        self._ready = True
        return self

    def eval_steps(self, part: str) -> slice | None:
        """The steps of a whole demonstration whose error scores ``part`` ("train" or "val").

        A split by time scores training on steps [0, T_cut) and validation on [T_cut, T) of
        the same demonstrations; the other splits score whole demonstrations (None).
        """
        self.setup()
        if self.split != "time" or not len(self.val_index):
            return None
        return slice(0, self.t_cut) if part == "train" else slice(self.t_cut, None)

    def set_statistics(self, mean: np.ndarray, scale: np.ndarray) -> MotionDataModule:
        """Use given training statistics (a trained run's) in place of the ones computed here.

        The demonstrations and both splits are renormalised; the subsequence loaders are not
        touched (evaluation and prediction work on whole demonstrations). Returns self.

        Raises:
            VaedmpError: the statistics are for another number of dimensions than the data.
        """
        self.setup()
        if len(mean) != self.n_dims:
            raise VaedmpError(
                f"the data has D={self.n_dims} dims but the run was trained on D={len(mean)}"
            )
        self.stats = (mean, scale)
        self.demos = self.demos.with_statistics(mean, scale)
        self.demos_train = self.demos.subset(self.train_index)
        self.demos_val = self.demos.subset(self.val_index) if len(self.val_index) else None
        return self

    # ------------------------------------------------------------------ shape
    @property
    def n_dims(self) -> int:
        """D, the joint dimensions of the data."""
        return self.setup().demos.n_dims

    @property
    def n_steps(self) -> int:
        """T, the steps of every demonstration."""
        return self.setup().demos.n_steps

    @property
    def classes(self) -> list[str]:
        """The movement types of the data, sorted."""
        return self.setup().demos.classes

    # ------------------------------------------------------------------ loaders
    def train_dataloader(self) -> BatchLoader:
        """Shuffled (seeded per epoch) batches of training subsequences."""
        self.setup()
        return BatchLoader(self.train_set, self.batch_size, shuffle=True, seed=self.seed)

    def val_dataloader(self) -> BatchLoader | None:
        """Batches of validation subsequences in order (None without a validation split)."""
        self.setup()
        if self.val_set is None:
            return None
        return BatchLoader(self.val_set, self.batch_size, shuffle=False)

    def config_dict(self) -> dict[str, Any]:
        """The keyword arguments that rebuild this data module (JSON-serialisable)."""
        return {
            "source": self.source,
            "n_steps": self.n_steps_requested,
            "l_sub": self.l_sub,
            "stride": self.stride,
            "batch_size": self.batch_size,
            "split": self.split,
            "val_fraction": self.val_fraction,
            "seed": self.seed,
            "options": dict(self.options),
        }
