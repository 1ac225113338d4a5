"""The ablations' verdicts: annealing (its three outcomes and the numbers behind each) and
where a wide ||dx/dz|| range comes from."""

from __future__ import annotations

import pytest

from vaedmp.experiments import ablations as A
from vaedmp.experiments import common as C

SIZE = {"l_sub": (1, 5, 20)}
BASE_GEN = [1.02, 1.03, 1.025]


def _found(no_anneal_recon: list[float], no_anneal_gen: list[float]) -> A._Found:
    ones = [1.0, 1.0, 1.0]
    found = A._Found()
    found.per_kind = {
        "baseline": {"recon": ones, "gen": BASE_GEN},
        "no_anneal": {"recon": no_anneal_recon, "gen": no_anneal_gen},
        "lsub1": {"recon": ones, "gen": [100.0, 101.0, 99.0]},
        "lsub5": {"recon": ones, "gen": [1.5, 1.6, 1.55]},
        "lsub20": {"recon": ones, "gen": BASE_GEN},
    }
    return found


@pytest.mark.parametrize(
    ("recon", "gen", "verdict"),
    [
        # generation 17 % worse without annealing
        ([1.0, 1.0, 1.0], [1.20, 1.21, 1.19], "**reproduced**"),
        # generation as good, but the noise carries 11 % more (recon lower, gen the same)
        ([0.92, 0.92, 0.92], BASE_GEN, "**partly reproduced**"),
        # gen/recon 3 % above the baseline's: beyond the seeds' spread, below 5 %
        ([1.0, 1.0, 1.0], [1.05, 1.06, 1.055], "**not reproduced**"),
    ],
)
def test_the_annealing_verdict_follows_the_rule(recon, gen, verdict):
    text = A._training_verdicts(_found(recon, gen), SIZE)[0]
    assert f": {verdict}" in text
    for other in {"**reproduced**", "**partly reproduced**", "**not reproduced**"} - {verdict}:
        assert f": {other}" not in text


def test_the_annealing_verdict_gives_the_seeds_and_the_bar_it_was_held_to():
    found = _found([1.0, 1.0, 1.0], [1.05, 1.06, 1.055])
    text = A._training_verdicts(found, SIZE)[0]
    assert "per seed 1.050, 1.060, 1.055 without, 1.020, 1.030, 1.025 with" in text
    diff, spread, floor = C.effect_bar(found.gap("no_anneal"), found.gap("baseline"))
    assert diff == pytest.approx(0.03) and floor == pytest.approx(0.05125)
    assert spread < diff < floor  # the case the rule exists for: beyond the spread, below 5 %
    assert (
        "the difference 0.030 against the seeds' spread 0.008 and 5 % of the reference, 0.051"
        in text
    )


def test_effect_bar_gives_a_one_seed_side_the_other_sides_spread():
    diff, spread, floor = C.effect_bar([2.0], [1.0, 1.2], margin=0.1)
    assert (diff, spread, floor) == pytest.approx((0.9, 0.2, 0.11))
    assert C.clearly_greater([2.0], [1.0, 1.2], margin=0.1)
    assert not C.clearly_greater([1.2], [1.0, 1.2], margin=0.1)  # 0.1 < the spread 0.2


PAPER = A.PAPER_DXDZ[1] / A.PAPER_DXDZ[0]


def _latent_found(grid: list[float], gid: list[float], vae: list[float]) -> A._Found:
    found = A._Found()
    found.dx = [{"grid_ratio": g, "unit_disk_ratio": 2.0, "demo_ratio": 3.0} for g in grid]
    found.dx_other = {"vae_dmp_2d_gid": gid, "vae_2d": vae}
    return found


@pytest.mark.parametrize(
    ("grid", "gid", "vae", "parts"),
    [
        (  # g widens it; without g as wide as the VAE
            [6.0, 6.2, 5.8],
            [3.4, 3.5, 3.3],
            [3.5, 3.6, 3.4],
            ["The residual g widens the range", "still more than twice", "as wide as the VAE's"],
        ),
        (  # one seed with g below the others: the spread hides the difference
            [2.98, 6.02, 6.79],
            [3.40, 3.69, 3.24],
            [2.95, 4.49, 3.30],
            ["does not measurably widen", "(seeds 3.24-3.69; with g 2.98-6.79)", "as wide as"],
        ),
        (  # without g still wider than the plain VAE: the latent DMP widens it
            [3.4, 3.5, 3.3],
            [3.4, 3.5, 3.3],
            [2.0, 2.1, 1.9],
            ["does not measurably widen", "wider than the VAE's: the latent DMP widens it"],
        ),
        (  # without g within twice the paper's ratio
            [5.0, 5.1, 4.9],
            [2.5, 2.6, 2.4],
            [2.5, 2.6, 2.4],
            ["The residual g widens the range", "Without g the ratio is within twice the paper's"],
        ),
    ],
)
def test_the_dxdz_range_is_traced_to_g_the_latent_dmp_or_neither(grid, gid, vae, parts):
    text = A._dxdz_reason(_latent_found(grid, gid, vae), PAPER)
    for part in parts:
        assert part in text


def test_the_smoothness_verdict_carries_the_reason_only_when_it_was_measured():
    found = _latent_found([6.0, 6.2, 5.8], [3.4, 3.5, 3.3], [3.5, 3.6, 3.4])
    found.sil = {"vae_dmp_2d": [0.3, 0.3, 0.3], "vae_2d": [0.2, 0.2, 0.2]}
    found.spacing = {"vae_dmp_2d": [1.0, 1.0, 1.0], "vae_2d": [1.2, 1.2, 1.2]}
    size = {"latent_seeds": (0, 1, 2)}
    smooth = A._latent_verdicts(found, size)[1]
    assert "**not reproduced**" in smooth and "Where the range comes from" in smooth
    found.dx_other = {}
    assert "Where the range comes from" not in A._latent_verdicts(found, size)[1]
