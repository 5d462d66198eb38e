"""What the library integrations share, without any RL library: the batch (numpy) AMR features
and network against the learner's compiled ones, and loading a genome from where amr-ray
keeps them (a results store, an `amr-ray export` directory)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _results_data import write_run

from amr_ray.export.source import SourceError
from amr_ray.integrations.genome import load_genome
from amr_ray.learner.amr import (
    augmentation,
    batch_augmentation,
    batch_features,
    batch_softmax_entropy,
    features,
    softmax_entropy,
)
from amr_ray.results.query import Results


def test_batch_features_and_network_equal_the_kernels() -> None:
    rng = np.random.default_rng(5)
    genome = rng.uniform(-1.0, 1.0, 25)
    n = 40
    s = rng.normal(0.0, 3.0, (n, 7))
    s[0] *= 1e3  # softmax of large values: the stable form must not overflow
    s2 = rng.normal(0.0, 3.0, (n, 7))
    delta, r = rng.normal(0.0, 2.0, n), rng.normal(-1.0, 2.0, n)
    x = batch_features(delta, r, s, s2)
    want = np.array([features(delta[i], r[i], s[i], s2[i]) for i in range(n)])
    np.testing.assert_allclose(x, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        batch_softmax_entropy(s), [softmax_entropy(v) for v in s], rtol=1e-12, atol=1e-12
    )
    a = batch_augmentation(genome, x)
    np.testing.assert_allclose(a, [augmentation(genome, xi) for xi in want], rtol=1e-12)
    assert a.shape == (n,) and np.ptp(a) > 0.1


def test_load_genome_from_a_results_store(tmp_path) -> None:
    run = write_run(str(tmp_path), name="pend", env="Pendulum-v1", generations=2, population=3)
    res = Results.open(run.results)
    trials = res.trials()
    best = res.best_trial()
    res.close()
    got = load_genome(run.results)  # 'best': the results store's best AMR trial
    assert got.trial_id == best.trial_id and got.env_id == "Pendulum-v1"
    np.testing.assert_array_equal(got.genome, np.asarray(best.genome, float))
    assert got.beta == 1.0 and got.gamma == 0.9
    other = trials[(trials.arm == "amr") & (trials.trial_id != best.trial_id)].iloc[0]
    np.testing.assert_array_equal(
        load_genome(run.results, other.trial_id).genome, np.asarray(other.genome, float)
    )
    assert load_genome(run.results).buffer_kwargs() == {
        "genome": got.genome.tolist(),
        "beta": 1.0,
        "reward_scale": 1.0,
    }
    baseline = trials[trials.arm == "baseline"].trial_id.iloc[0]
    with pytest.raises(SourceError, match="baseline trial: it has no genome"):
        load_genome(run.results, baseline)
    with pytest.raises(SourceError, match="no trial results"):
        load_genome(str(tmp_path / "nothing"))


def test_load_genome_from_an_export(tmp_path) -> None:
    pytest.importorskip("torch")  # the [export] extra
    from amr_ray.export.torch_modules import export_agent

    genome = np.random.default_rng(2).uniform(-1.0, 1.0, 25)
    agent = {
        "obs_dim": 3, "act_dim": 1, "actor_hidden": 4, "action_low": [-2.0],
        "action_high": [2.0], "actor": np.zeros(3 * 4 + 4 + 4 + 1), "genome": genome,
        "beta": 0.25, "trial_id": "g001-amr-02", "env_id": "Pendulum-v1",
    }  # fmt: skip
    export_agent(agent, tmp_path / "exp", gamma=0.97)
    got = load_genome(tmp_path / "exp", trial="ignored")
    np.testing.assert_array_equal(got.genome, genome)
    assert (got.beta, got.gamma, got.trial_id) == (0.25, 0.97, "g001-amr-02")
    meta = json.loads((tmp_path / "exp" / "meta.json").read_text())
    meta["genome"] = None
    (tmp_path / "exp" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(SourceError, match="has no genome"):
        load_genome(tmp_path / "exp")
