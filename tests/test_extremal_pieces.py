"""The static number of event windows of the extremal rasters (`extremals.piece_tries`).

`extremal_raster` first tries fewer windows than the worst-case bound `pieces_needed` and
repeats with more where an extremal may have been cut short (`rollouts.may_be_truncated`).
References: the windows each rollout uses, counted on a run with many more windows (the
predicate must flag exactly the runs in which a rollout was still going when its last window
began), and the raster computed with the bound itself (the tries must not change a cell).
"""

import warnings

import jax
import numpy as np
import pytest

from reachset import extremals as ex
from reachset.rollouts import Kind, default_horizon, may_be_truncated
from tests.tiers import slow

# small raster sizes: a program that compiles in seconds
SMALL = dict(n_cells=(48, 48), n_levels=32, n_dirs=256, sizes=(128, 8, 4, 16, 32))


def _windows_used(pieces) -> np.ndarray:
    """Per rollout, the windows before its first END piece (it ended in the last of them)."""
    return np.argmax(np.asarray(pieces.kind) == Kind.END, axis=1)


@pytest.mark.parametrize("joint", [(0.3, 0.2), (50.0, 0.0), (0.01, 0.97)])
def test_truncation_flag_is_exactly_a_rollout_live_into_its_last_window(joint):
    a, d = joint
    horizon = float(default_horizon(a, d))
    seqs = ex.bang_sequences(d, 1.0, 64)
    roll = jax.jit(ex._pieces, static_argnums=4)
    big = roll(seqs, a, d, horizon, 512)
    used = _windows_used(big)
    assert not bool(may_be_truncated(big)) and used.max() < 512
    # the edge of the flag (a program per window count: the fewest that test it)
    for n in sorted({2, int(used.max()) - 1, int(used.max()), int(used.max()) + 1}):
        if n < 1:
            continue
        pieces = roll(seqs, a, d, horizon, n)
        assert bool(may_be_truncated(pieces)) == (used.max() >= n), n
        if used.max() < n:  # complete: the big run's pieces, bit for bit
            for got, want in zip(pieces, big, strict=True):
                np.testing.assert_array_equal(np.asarray(got), np.asarray(want)[:, : n + 1])


def _same(r1, r2):
    return all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(r1, r2, strict=True)
    )


def _counting_tries(monkeypatch):
    calls = []
    original = ex._checked_raster_jit

    def counted(*args, **kwargs):
        calls.append(kwargs["n_pieces"])
        return original(*args, **kwargs)

    monkeypatch.setattr(ex, "_checked_raster_jit", counted)
    return calls


@slow  # two raster programs (8 and 17 windows): 41 s of a cold default suite
def test_a_try_cut_short_is_repeated_and_gives_the_bound_s_raster(monkeypatch):
    a, d = 0.3, 0.2  # extremals of 10-17 windows; a first try of 8 cuts them short
    monkeypatch.setattr(ex, "N_PIECES_FIRST", 8)
    calls = _counting_tries(monkeypatch)
    needed = ex.pieces_needed(a, d)
    assert ex.piece_tries(a, d) == (8, needed, 4 * needed)
    raster = ex.extremal_raster(a, d, **SMALL)
    assert calls == [8, needed]
    assert _same(raster, ex.extremal_raster(a, d, n_pieces=needed, **SMALL))
    assert int(np.sum(raster.mask_reach)) > 0 and int(np.sum(raster.mask_brake)) > 0


@slow  # the same two raster programs
def test_too_few_given_windows_warn(monkeypatch):
    with pytest.warns(RuntimeWarning, match="n_pieces"):
        ex.extremal_raster(0.3, 0.2, n_pieces=8, **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ex.extremal_raster(0.3, 0.2, n_pieces=ex.pieces_needed(0.3, 0.2), **SMALL)


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_bad_windows_are_refused_before_any_compute(bad):
    with pytest.raises(ValueError, match="n_pieces must be an integer >= 1"):
        ex.extremal_raster(0.3, 0.2, n_pieces=bad, **SMALL)


@slow  # three raster programs (64, 128 and 256 windows)
@pytest.mark.parametrize("joint", [(0.01, 0.0), (50.0, 0.0), (0.0213, 0.0)])
def test_default_windows_give_the_bound_s_raster(monkeypatch, joint):
    calls = _counting_tries(monkeypatch)
    raster = ex.extremal_raster(*joint, **SMALL)
    assert calls[0] == min(ex.N_PIECES_FIRST, ex.pieces_needed(*joint))
    assert _same(raster, ex.extremal_raster(*joint, n_pieces=ex.pieces_needed(*joint), **SMALL))
