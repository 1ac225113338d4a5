"""The platform's errors survive the trip from a worker process to its parent whole."""

from __future__ import annotations

import pickle

import pytest

from vaedmp.errors import ConfigError, DataError, VaedmpError
from vaedmp.train.parallel import Pool


@pytest.mark.parametrize(
    "error",
    [
        ConfigError("trainer.max_epochs", 0, "an integer >= 1"),
        DataError("NaN at step 3", "clip.txt", 7),
        DataError("no such clip"),
        VaedmpError("one line"),
    ],
    ids=["config", "data-with-line", "data", "base"],
)
def test_errors_pickle_with_their_fields(error):
    back = pickle.loads(pickle.dumps(error))
    assert type(back) is type(error) and str(back) == str(error)
    assert vars(back) == vars(error)


def test_a_config_error_in_a_training_worker_reaches_the_parent_as_itself(tmp_path):
    """It came back as a BrokenProcessPool traceback: the error could not be unpickled."""
    bad = {"name": "bad", "model": {"family": "vae_dmp"}, "trainer": {"max_epochs": 0}}
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with pytest.raises(ConfigError) as err, Pool(1, uri, tmp_path / "out") as pool:
        pool.submit([(bad, "bad")])
        list(pool.finished())
    assert err.value.key == "trainer.max_epochs" and err.value.value == 0
