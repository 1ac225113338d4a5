"""Subsequence index, datasets, loaders and splits of vaedmp.data.datamodule."""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import pytest
import torch

from conftest import make_demos
from vaedmp.data.batch import Batch
from vaedmp.data.datamodule import (
    BatchLoader,
    MotionDataModule,
    SubsequenceIndex,
    split_by_demo,
    split_leave_one_out,
    subsequence_count,
)
from vaedmp.errors import ConfigError, DataError


@pytest.mark.parametrize(
    "t,l_sub,stride", [(20, 5, 1), (20, 5, 3), (20, 20, 1), (21, 4, 4), (7, 3, 2)]
)
def test_subsequence_count_and_indices_are_exact(t, l_sub, stride):
    idx = SubsequenceIndex.build([0, 2], l_sub, stride, n_steps=t)
    per_demo = (t - l_sub) // stride + 1
    assert subsequence_count(t, l_sub, stride) == per_demo
    assert len(idx) == 2 * per_demo
    expected = list(range(0, t - l_sub + 1, stride))
    assert idx.t0[:per_demo].tolist() == expected
    assert idx.t0[per_demo:].tolist() == expected
    assert idx.demo.tolist() == [0] * per_demo + [2] * per_demo
    assert (idx.t0 + l_sub <= t).all()


def test_count_is_zero_when_too_short():
    assert subsequence_count(4, 5) == 0


def test_batch_contract(tiny_demos):
    dm = MotionDataModule(
        demos=tiny_demos, l_sub=5, stride=2, batch_size=7, val_fraction=0.34
    ).setup()
    ds = dm.train_set
    b = ds.batch(torch.arange(len(ds)))
    assert isinstance(b, Batch)
    n_train, t, d = len(dm.train_index), tiny_demos.n_steps, tiny_demos.n_dims
    assert b.x.shape == (len(ds), 5, d) and b.t.shape == (len(ds), 5)
    assert b.demo.shape == (len(ds), t, d) and b.x_start.shape == (len(ds), d)
    assert len(ds) == n_train * ((t - 5) // 2 + 1)
    norm = torch.as_tensor(dm.demos.normalised(), dtype=torch.float32)
    for i in (0, 3, len(ds) - 1):
        di, t0 = int(b.demo_index[i]), int(b.t[i, 0])
        assert torch.equal(b.t[i], torch.arange(t0, t0 + 5))
        assert torch.allclose(b.x[i], norm[di, t0 : t0 + 5])
        assert torch.allclose(b.x_start[i], norm[di, 0]) and torch.allclose(
            b.x_goal[i], norm[di, -1]
        )
        assert torch.allclose(b.demo[i], norm[di])
        assert int(b.label[i]) == tiny_demos.label_index[di]
    single = ds[2]
    assert len(single) == 1 and torch.equal(single.x[0], b.x[2])


def test_loader_shuffles_per_epoch_and_covers_everything(tiny_demos):
    dm = MotionDataModule(demos=tiny_demos, l_sub=5, batch_size=8, val_fraction=0.0, seed=3).setup()
    loader = dm.train_dataloader()
    assert len(loader) == int(np.ceil(len(dm.train_set) / 8))
    epoch0 = list(loader)
    keys0 = [(int(d), int(t)) for b in epoch0 for d, t in zip(b.demo_index, b.t[:, 0])]
    assert len(keys0) == len(set(keys0)) == len(dm.train_set)
    again = [(int(d), int(t)) for b in loader for d, t in zip(b.demo_index, b.t[:, 0])]
    assert again == keys0  # the same epoch gives the same order
    loader.sampler.set_epoch(1)
    keys1 = [(int(d), int(t)) for b in loader for d, t in zip(b.demo_index, b.t[:, 0])]
    assert keys1 != keys0 and sorted(keys1) == sorted(keys0)
    other = MotionDataModule(demos=tiny_demos, l_sub=5, batch_size=8, val_fraction=0.0, seed=3)
    other_loader = other.train_dataloader()
    assert [
        (int(d), int(t)) for b in other_loader for d, t in zip(b.demo_index, b.t[:, 0])
    ] == keys0
    val = BatchLoader(dm.train_set, 5, shuffle=False)
    assert [int(v) for b in val for v in b.t[:, 0]][:3] == [0, 1, 2]


def test_demo_split_is_stratified_seeded_and_keeps_a_training_demo_per_class():
    labels = ["a"] * 5 + ["b"] * 2 + ["c"]
    train, val = split_by_demo(labels, 0.4, seed=1)
    assert sorted(train.tolist() + val.tolist()) == list(range(8))
    assert not set(train) & set(val)
    for c in "abc":
        assert any(labels[i] == c for i in train)
    assert [labels[i] for i in val].count("a") == 2
    assert split_by_demo(labels, 0.4, seed=1)[1].tolist() == val.tolist()
    assert any(split_by_demo(labels, 0.4, seed=s)[1].tolist() != val.tolist() for s in range(2, 8))
    # every class has one demo: validation stays empty rather than losing a class
    assert split_by_demo(["a", "b"], 0.5, 0)[1].size == 0


def test_normalisation_uses_training_statistics_only(tiny_demos):
    dm = MotionDataModule(demos=tiny_demos, l_sub=5, val_fraction=0.34, seed=0).setup()
    train_mean = tiny_demos.values[dm.train_index].reshape(-1, tiny_demos.n_dims).mean(0)
    assert np.allclose(dm.stats[0], train_mean)
    assert not np.allclose(train_mean, tiny_demos.values.reshape(-1, tiny_demos.n_dims).mean(0))
    assert np.allclose(
        dm.demos_train.normalised().reshape(-1, tiny_demos.n_dims).mean(0), 0, atol=1e-12
    )
    assert dm.demos_val is not None and set(dm.demos_val.labels) <= set(tiny_demos.labels)


def test_time_split(tiny_demos):
    dm = MotionDataModule(demos=tiny_demos, l_sub=4, split="time", val_fraction=0.3).setup()
    t_cut = dm.t_cut
    assert t_cut == 14
    assert (dm.train_set.index.t0 + 4 <= t_cut).all()
    assert (dm.val_set.index.t0 >= t_cut).all()
    assert len(dm.val_set) == tiny_demos.n_demos * ((20 - t_cut - 4) + 1)
    assert np.allclose(dm.stats[0], tiny_demos.values[:, :t_cut].reshape(-1, 4).mean(0))
    with pytest.raises(DataError, match="l_sub=8"):
        MotionDataModule(demos=tiny_demos, l_sub=8, split="time", val_fraction=0.3).setup()


def test_no_demonstration_to_hold_out_is_a_warning_naming_the_fix(tiny_demos, caplog):
    one_each = replace(tiny_demos, labels=[f"clip{i}" for i in range(tiny_demos.n_demos)])
    for split in ("demo", "leave_one_out"):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="vaedmp.data.datamodule"):
            dm = MotionDataModule(demos=one_each, l_sub=5, split=split, val_fraction=0.34)
            dm.setup()
        assert dm.val_set is None
        assert "no validation split" in caplog.text and "labels" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="vaedmp.data.datamodule"):
        MotionDataModule(demos=one_each, l_sub=5, val_fraction=0.0).setup()  # none was asked
        MotionDataModule(demos=tiny_demos, l_sub=5, val_fraction=0.34).setup()
    assert "no validation split" not in caplog.text


def test_too_short_demonstrations_name_l_sub_and_t():
    demos = make_demos(n_steps=6)
    with pytest.raises(DataError, match=r"T=6.*l_sub=10"):
        MotionDataModule(demos=demos, l_sub=10).setup()


def test_bad_arguments_raise_config_errors(tiny_demos):
    with pytest.raises(ConfigError, match="data.split"):
        MotionDataModule(demos=tiny_demos, split="random")
    with pytest.raises(ConfigError, match="data.val_fraction"):
        MotionDataModule(demos=tiny_demos, val_fraction=1.0)
    with pytest.raises(ConfigError, match="data.stride"):
        MotionDataModule(demos=tiny_demos, stride=0)


def test_leave_one_out_holds_out_one_demo_of_each_type_with_two_or_more():
    labels = ["a"] * 4 + ["b"] * 2 + ["c"]  # c has one demonstration: it stays in training
    train, val = split_leave_one_out(labels, seed=0)
    assert sorted([labels[i] for i in val]) == ["a", "b"]
    assert sorted(np.concatenate([train, val]).tolist()) == list(range(len(labels)))
    assert 6 in train
    assert not set(train) & set(val)
    # seeded: the same seed the same choice, and over seeds the held-out "a" changes
    assert split_leave_one_out(labels, seed=0)[1].tolist() == val.tolist()
    chosen = {int(split_leave_one_out(labels, seed=s)[1][0]) for s in range(20)}
    assert len(chosen) > 1


def test_leave_one_out_data_module_validates_on_the_held_out_demos(tiny_demos):
    dm = MotionDataModule(
        source="tiny",
        n_steps=None,
        l_sub=5,
        split="leave_one_out",
        val_fraction=0.0,
        demos=tiny_demos,
    ).setup()
    assert len(dm.val_index) == len(tiny_demos.classes)
    assert sorted(dm.demos_val.labels) == sorted(tiny_demos.classes)
    val_demos = {int(i) for b in dm.val_dataloader() for i in b.demo_index}
    assert val_demos == set(dm.val_index.tolist())
