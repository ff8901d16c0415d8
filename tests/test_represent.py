"""The represent phase on small datasets written here: exact dataset statistics, epochs that pass every
unit once, batches that depend on seed and update alone, vmapped seeds equal to separate runs, a crash
that resumes to the same encoder, every learner and negative kind, the GMM grid, and the artifacts
(encoder and GMM) that refuse damage."""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest

from gcpi.algorithms.representation import encoder as encoder_lib
from gcpi.algorithms.representation.encoder import EncoderConfig
from gcpi.algorithms.representation.expectile import ExpectileConfig
from gcpi.algorithms.representation.gmm import GaussianMixtureArrays, GMMConfig
from gcpi.algorithms.representation.inverse_dynamics import InverseDynamicsConfig
from gcpi.algorithms.representation.simclr import SimCLRConfig
from gcpi.algorithms.representation.temporal_distance import TemporalDistanceConfig
from gcpi.analysis.retention import RetentionConfig
from gcpi.data import Dataset, DatasetWriter
from gcpi.data.artifacts import EncoderCorrupt, GMMCorrupt, load_encoder, load_gmm, save_encoder, save_gmm
from gcpi.phases import PHASES, represent
from gcpi.phases import represent_learners as rl
from gcpi.phases.context import MemoryContext

POINT_ENV = {"agent": "point", "maze": "umaze", "max_episode_steps": 60}
CORNERS = np.array([(0.0, 0.0), (8.0, 0.0), (8.0, 8.0), (0.0, 8.0)])


def corridor_episode(rng: np.random.Generator, length: int) -> dict[str, np.ndarray]:
    """A point walking the U-corridor from (0, 0) at a random speed, with noise: (length + 1) states."""
    speed = rng.uniform(0.2, 0.5)
    s = np.minimum(np.arange(length + 1) * speed, 24.0)  # arc length along the corridor
    leg = np.minimum((s // 8).astype(int), 2)
    xy = CORNERS[leg] + (CORNERS[leg + 1] - CORNERS[leg]) * ((s - 8 * leg) / 8)[:, None]
    xy += rng.normal(0.0, 0.2, xy.shape)
    vel = np.diff(xy, axis=0, prepend=xy[:1])
    states = np.concatenate([xy, vel], axis=1).astype(np.float32)
    return {"obs": states[:-1], "next_obs": states[1:], "action": rng.uniform(-1, 1, (length, 2)).astype(np.float32),
            "terminated": np.zeros(length, bool), "truncated": np.arange(length) == length - 1}


def write_dataset(root, n_episodes: int = 12, length: int = 60, seed: int = 0, episodes=None) -> Dataset:
    rng = np.random.default_rng(seed)
    with DatasetWriter(root, 4, 2, shard_size=300, env_spec=POINT_ENV, run={"run_id": "synthetic"}) as writer:
        for episode in episodes or (corridor_episode(rng, length) for _ in range(n_episodes)):
            writer.add_episode(episode)
    return Dataset(root)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Dataset:
    return write_dataset(tmp_path_factory.mktemp("ds") / "ds")


SMALL = {"encoder": EncoderConfig(hidden=(32, 32), z_dim=8),
         "simclr": SimCLRConfig(batch_size=64, projection_hidden=(32,), projection_dim=16),
         "temporal_distance": TemporalDistanceConfig(n_states=40),
         "inverse_dynamics": InverseDynamicsConfig(batch_size=64, head_hidden=(32,)),
         "expectile": ExpectileConfig(hidden=(32, 32), latent_dim=8, batch_size=64),
         "retention": RetentionConfig(hidden=(32,), epochs=2, max_states=400),
         "gmm": GMMConfig(n_components=(2,), covariance_types=("diag",), max_iter=20, max_samples=500)}


def config(root, gmm: GMMConfig | None = None, **represent_keys) -> represent.RepresentSections:
    """A small represent experiment on the dataset at ``root`` (``represent`` keys as given)."""
    keys = {"epochs": 2, "report_every": 5, "checkpoint_every": 0, "updates_per_dispatch": 4, **represent_keys}
    return represent.RepresentSections(
        data=represent.DataConfig(dataset=str(root), eval_states=500), represent=represent.RepresentConfig(**keys),
        **{**SMALL, **({"gmm": gmm} if gmm else {})})


def run(cfg, seed: int = 0, ctx=None):
    ctx = ctx or MemoryContext(seed=seed)
    return represent.run(cfg, ctx), ctx


def encoder_of(ctx, target: str = "encoder"):
    params, manifest = load_encoder(ctx.workdir / "artifacts" / target)
    return params, manifest


# -- statistics, epochs, batches ------------------------------------------------------------------


def test_dataset_statistics_are_exact_across_chunks(dataset, monkeypatch):
    monkeypatch.setattr(rl, "_STATS_CHUNK", 97)  # many uneven chunks, merged pairwise
    stats = rl.dataset_stats(dataset)
    obs = dataset.gather("obs", np.arange(len(dataset))).astype(np.float64)
    np.testing.assert_allclose(stats.mean, obs.mean(0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(stats.std, obs.std(0), rtol=1e-12)
    np.testing.assert_array_equal(stats.low, obs.min(0))
    np.testing.assert_array_equal(stats.high, obs.max(0))


def test_an_epoch_takes_every_unit_once_and_the_next_epoch_reshuffles():
    order = rl.EpochOrder(units=103, batch_units=10)
    assert order.per_epoch == 10
    first = np.concatenate([order.units_of(0, u) for u in range(10)])
    assert len(np.unique(first)) == 100  # every unit at most once; 3 wait for a later shuffle
    second = np.concatenate([order.units_of(0, u) for u in range(10, 20)])
    assert len(np.unique(second)) == 100 and not np.array_equal(first, second)
    assert not np.array_equal(first, np.concatenate([order.units_of(1, u) for u in range(10)]))  # per seed
    small = rl.EpochOrder(units=5, batch_units=8)  # an epoch shorter than a batch wraps round
    assert sorted(set(small.units_of(0, 0).tolist())) == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("method", ["simclr", "temporal_distance", "expectile"])
def test_a_batch_depends_on_its_seed_and_update_alone(dataset, method):
    cfg = config(dataset.root, method=method)
    learner = represent.make_learner(cfg, dataset, rl.dataset_stats(dataset), None)
    order = rl.EpochOrder(learner.units, learner.batch_units)
    whole = rl.chunk_batches(learner, dataset, order, [3, 4], 2, 4)  # seeds 3, 4; updates 2..5
    for key, value in whole.items():
        assert value.shape[:2] == (2, 4), key
    fresh = rl.EpochOrder(learner.units, learner.batch_units)  # another run, K = 2, seed 4 alone
    parts = [rl.chunk_batches(learner, dataset, fresh, [4], start, 2) for start in (2, 4)]
    for key in whole:
        np.testing.assert_array_equal(whole[key][1], np.concatenate([p[key][0] for p in parts]), err_msg=key)


def test_simclr_positives_are_later_states_of_the_same_episode(dataset):
    rng = np.random.default_rng(0)
    index = rng.integers(0, len(dataset), 500)
    positive, k, episode = dataset.pair_rows(rng, index, max_k=3)
    assert np.all((k >= 1) & (k <= 3))
    assert np.array_equal(dataset.episode_of(positive), episode)  # s_{t+k} = next_obs of row t+k-1
    assert np.array_equal(dataset.episode_of(index), episode)


# -- the phase --------------------------------------------------------------------------------------


def test_a_run_reports_scores_and_logs_heatmaps_retention_and_an_encoder_f_can_be_rebuilt_from(dataset):
    metrics, ctx = run(config(dataset.root))
    for name in ("geodesic_score", "geodesic_score/0_8", "leakage", "wall_ratio", "xy/geodesic_score",
                 "retention/test_mse", "retention/train_abs_x", "temporal_loss", "steps_per_s"):
        assert np.isfinite(metrics[name]), name
    assert metrics["xy/wall_ratio"] == pytest.approx(1.0, abs=0.15)  # raw x, y does not see the wall
    names = {p.relative_to(ctx.workdir / "artifacts").as_posix() for p in ctx.artifacts}
    assert {"plots/heatmaps.png", "retention/curves.png", "retention/curves.csv", "encoder/manifest.json",
            "encoder/params.msgpack"} <= names
    params, manifest = encoder_of(ctx)
    assert manifest["dataset"]["reference"] == str(dataset.root) and manifest["dataset"]["run_id"] == "synthetic"
    assert manifest["dataset"]["n_transitions"] == len(dataset) and manifest["seed"] == 0
    assert manifest["architecture"] == {"obs_dim": 4, "hidden": [32, 32], "z_dim": 8, "tanh": False}
    obs = dataset.gather("obs", np.arange(len(dataset)))
    np.testing.assert_allclose(manifest["normalisation"]["mean"], obs.mean(0), rtol=1e-5, atol=1e-6)
    z = np.asarray(encoder_lib.encode(params, obs[:5]))
    assert z.shape == (5, 8) and np.all(np.isfinite(z))
    steps = [step for step, m in ctx.reports if "temporal_loss" in m]
    total = 2 * dataset.n_episodes  # one episode per update, every episode once per epoch
    assert steps[-1] == total and steps == sorted(steps)


def test_vmapped_seeds_give_each_seed_the_result_of_its_own_run(dataset):
    together, ctx = run(config(dataset.root, seeds=2, probe_retention=False))
    for i, seed in enumerate((0, 1)):
        alone, own = run(config(dataset.root, probe_retention=False), seed=seed)
        vmapped, _ = encoder_of(ctx, f"encoders/seed_{seed}")
        separate, _ = encoder_of(own)
        # The output layer's bias moves every z alike: the temporal distance's loss, a function of the
        # differences f(a) - f(b), has no gradient there but rounding noise, which Adam scales to full steps,
        # so it differs between the vmapped and the separate programs on some CPUs (measured on an AMD EPYC:
        # 1.2e-3 on a 1.5e-3 bias after one epoch, every other leaf within 3e-8). It is compared through what
        # it cannot change, the encodings up to that shift; every other leaf is compared as it is.
        last = f"Dense_{len(separate.net) - 1}"
        for layer, weights in separate.net.items():
            for name, value in weights.items():
                if (layer, name) != (last, "bias"):
                    np.testing.assert_allclose(np.asarray(vmapped.net[layer][name]), np.asarray(value),
                                               rtol=2e-5, atol=2e-6, err_msg=f"{layer}/{name}")
        for a, b in ((vmapped.mean, separate.mean), (vmapped.std, separate.std), (vmapped.tanh, separate.tanh)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert not bool(separate.tanh)  # without tanh, a shift of every z is all the bias can do
        states = dataset.gather("obs", np.arange(256))
        z_vmapped, z_separate = (np.asarray(encoder_lib.encode(p, states), np.float64) for p in (vmapped, separate))
        np.testing.assert_allclose(z_vmapped - z_vmapped.mean(0), z_separate - z_separate.mean(0),
                                   rtol=2e-5, atol=2e-6)
        assert together[f"seed_{seed}/geodesic_score"] == pytest.approx(alone["geodesic_score"], abs=1e-3)
        assert together[f"seed_{seed}/temporal_loss"] == pytest.approx(alone["temporal_loss"], rel=1e-4)
    assert together["geodesic_score"] == pytest.approx(
        (together["seed_0/geodesic_score"] + together["seed_1/geodesic_score"]) / 2)
    first, _ = encoder_of(ctx)  # encoder/ is the trial's own seed
    np.testing.assert_array_equal(np.asarray(first.mean), np.asarray(encoder_of(ctx, "encoders/seed_0")[0].mean))


class Crash(Exception):
    pass


class CrashingContext(MemoryContext):
    """Raises once, at the first report at or after ``crash_at`` updates."""

    def __init__(self, crash_at, **kwargs):
        super().__init__(**kwargs)
        self.crash_at = crash_at

    def report(self, metrics, step):
        super().report(metrics, step)
        if self.crash_at is not None and step >= self.crash_at and "temporal_loss" in metrics:
            self.crash_at = None
            raise Crash(step)


def test_a_crashed_run_resumes_from_its_checkpoint_to_the_encoder_of_an_uninterrupted_run(dataset):
    cfg = config(dataset.root, epochs=3, checkpoint_every=8, report_every=4, probe_retention=False)
    _, straight = run(cfg)
    ctx = CrashingContext(crash_at=20, seed=0)
    with pytest.raises(Crash):
        run(cfg, ctx=ctx)
    assert [step for step, _ in ctx.checkpoints] == [8, 16]
    seen = len(ctx.reports)
    run(cfg, ctx=ctx)  # the same context: its last checkpoint is the one at 16
    trained = [step for step, m in ctx.reports[seen:] if "temporal_loss" in m]
    assert trained[0] == 20 and trained[-1] == 3 * dataset.n_episodes  # from the checkpoint on, not from 0
    resumed, _ = encoder_of(ctx)
    expected, _ = encoder_of(straight)
    for a, b in zip(jax.tree_util.tree_leaves(resumed), jax.tree_util.tree_leaves(expected), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize(("method", "negatives", "loss"), [
    ("simclr", "none", "simclr_loss"),
    ("inverse_dynamics", "none", "inverse_loss"),
    ("expectile", "none", "expectile_loss"),
    ("temporal_distance", "random", "temporal_negative_error"),
    ("temporal_distance", "uniform", "temporal_negative_error"),
    ("temporal_distance", "cheated", "temporal_negative_error"),
    ("temporal_distance", "gmm", "temporal_negative_error"),
])
def test_every_learner_and_negative_kind_trains_and_leaves_an_encoder(dataset, method, negatives, loss):
    cfg = config(dataset.root, method=method, negatives=negatives, epochs=1, probe_retention=False)
    metrics, ctx = run(cfg)
    assert np.isfinite(metrics[loss]) and np.isfinite(metrics["geodesic_score"])
    params, manifest = encoder_of(ctx)
    assert manifest["learner"]["method"] == method and manifest["learner"]["negatives"] == negatives
    assert encoder_lib.architecture(params)["z_dim"] == 8
    assert (represent.run_tags(cfg).get("privileged") == "true") == (negatives == "cheated")


def test_negatives_are_refused_for_a_learner_that_takes_none(dataset):
    with pytest.raises(Exception, match="negatives are for method temporal_distance"):
        config(dataset.root, method="simclr", negatives="random")
    assert PHASES["represent"].required == (("data", "dataset"),)


def test_cheated_negatives_sit_in_the_walls_and_gmm_ones_are_the_least_likely(dataset):
    cfg = config(dataset.root, negatives="cheated")
    stats = rl.dataset_stats(dataset)
    layout = represent.Layout.get("umaze")
    source, _ = represent._negative_source(cfg, MemoryContext(), dataset, stats, layout, None)
    learner = represent.make_learner(cfg, dataset, stats, source)
    batch = rl.chunk_batches(learner, dataset, rl.EpochOrder(learner.units, 1), [0], 0, 3)
    xy = batch["negatives"][..., :2].reshape(-1, 2)
    assert batch["negatives"].shape == (1, 3, 50, 4)
    assert not np.any(layout.is_free(xy))  # every negative's x, y is inside the block
    gmm_cfg = config(dataset.root, negatives="gmm")
    source, kept = represent._negative_source(gmm_cfg, MemoryContext(), dataset, stats, layout, None)
    model = GaussianMixtureArrays.from_arrays(kept["gmm_best"])
    candidates = np.random.default_rng(0).uniform(source.box.low, source.box.high, (5000, 4))
    cut = np.quantile(model.log_likelihood(candidates), 0.2)
    negatives = source.plan(np.random.default_rng(1))[1]["negatives"]
    assert np.mean(model.log_likelihood(negatives) <= cut) > 0.9


# -- the GMM ------------------------------------------------------------------------------------------


def blobs(n: int = 3, per: int = 200, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """Episodes whose states sit in ``n`` tight blobs (one per episode)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        centre = np.array([4.0 * i, 0.0, 0.0, 0.0])
        states = (centre + rng.normal(0, 0.1, (per + 1, 4))).astype(np.float32)
        out.append({"obs": states[:-1], "next_obs": states[1:], "action": np.zeros((per, 2), np.float32),
                    "terminated": np.zeros(per, bool), "truncated": np.arange(per) == per - 1})
    return out


def test_the_gmm_method_fits_the_grid_keeps_the_best_by_bic_and_resumes_without_refitting(tmp_path, monkeypatch):
    ds = write_dataset(tmp_path / "blobs", episodes=blobs())
    grid = GMMConfig(n_components=(1, 3, 5), covariance_types=("diag", "spherical"), max_iter=50)
    cfg = config(ds.root, gmm=grid, method="gmm")
    ctx = MemoryContext()
    fitted = []
    real = represent.gmm_lib.fit_one
    monkeypatch.setattr(represent.gmm_lib, "fit_one", lambda *a, **k: fitted.append(a[1:3]) or real(*a, **k))
    ctx.save_checkpoint({"fits": {}}, 0)  # as if a first attempt had died before its first fit
    metrics = represent.run(cfg, ctx)
    assert len(fitted) == 6 and metrics["gmm/n_components"] in (3.0, 5.0)
    assert metrics["gmm/bic"] == min(v for k, v in metrics.items() if k.startswith("gmm/bic/"))
    model, manifest = load_gmm(ctx.workdir / "artifacts" / "gmm")
    assert manifest["bic"] == metrics["gmm/bic"] and len(manifest["grid_bic"]) == 6
    assert model.n_components == metrics["gmm/n_components"]
    assert manifest["dataset"]["n_transitions"] == len(ds)
    fitted.clear()
    again = represent.run(cfg, ctx)  # every grid point is in the last checkpoint: nothing is fitted again
    assert fitted == [] and again["gmm/bic"] == metrics["gmm/bic"]
    # a temporal distance with gmm negatives reads that GMM by reference
    td = config(ds.root, negatives="gmm", gmm_model=str(ctx.workdir / "artifacts" / "gmm"), epochs=1,
                probe_retention=False)
    assert np.isfinite(represent.run(td, MemoryContext())["temporal_negative_error"])
    assert fitted == []


# -- artifacts ---------------------------------------------------------------------------------------


def test_an_encoder_artifact_round_trips_and_refuses_damage(tmp_path):
    params = encoder_lib.init(jax.random.PRNGKey(0), np.arange(4.0), np.full(4, 2.0),
                              encoder_lib.EncoderConfig(hidden=(8,), z_dim=3, tanh=True))
    directory = save_encoder(tmp_path / "enc", params, {"seed": 7})
    loaded, manifest = load_encoder(directory)
    obs = np.random.default_rng(0).normal(size=(6, 4)).astype(np.float32)
    np.testing.assert_array_equal(encoder_lib.encode(loaded, obs), encoder_lib.encode(params, obs))
    assert manifest["seed"] == 7 and manifest["architecture"]["tanh"] is True

    raw = (directory / "params.msgpack").read_bytes()
    flipped = bytearray(raw)
    flipped[len(raw) // 2] ^= 0x01
    (directory / "params.msgpack").write_bytes(bytes(flipped))
    with pytest.raises(EncoderCorrupt, match="checksum mismatch"):
        load_encoder(directory)
    (directory / "params.msgpack").write_bytes(raw)
    edited = dict(manifest, normalisation={"mean": [9.0] * 4, "std": manifest["normalisation"]["std"]})
    (directory / "manifest.json").write_text(json.dumps(edited))
    with pytest.raises(EncoderCorrupt, match="input mean differs"):
        load_encoder(directory)
    (directory / "manifest.json").write_text("{not json")
    with pytest.raises(EncoderCorrupt, match="not JSON"):
        load_encoder(directory)
    with pytest.raises(FileNotFoundError):
        load_encoder(tmp_path / "nothing")


def test_a_gmm_artifact_round_trips_without_pickle_and_refuses_damage(tmp_path):
    rng = np.random.default_rng(0)
    model = GaussianMixtureArrays("diag", np.array([0.25, 0.75]), rng.normal(size=(2, 3)),
                                  rng.uniform(0.5, 1.0, (2, 3)), rng.uniform(1.0, 2.0, (2, 3)))
    directory = save_gmm(tmp_path / "gmm", model, {"bic": 1.5})
    loaded, manifest = load_gmm(directory)
    for field in dataclasses.fields(model):
        np.testing.assert_array_equal(getattr(loaded, field.name), getattr(model, field.name))
    assert manifest["n_components"] == 2 and manifest["bic"] == 1.5
    path = directory / "model.npz"
    raw = bytearray(path.read_bytes())
    raw[-10] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(GMMCorrupt, match="checksum mismatch"):
        load_gmm(directory)


def test_the_scores_read_no_state_that_escaped_or_turned_over(tmp_path):
    rng = np.random.default_rng(1)
    episodes = [corridor_episode(rng, 60) for _ in range(4)]
    episodes[1]["flipped"] = np.ones(60, bool)  # a whole episode on its back
    episodes[2]["escaped"] = np.arange(60) < 30
    ds = write_dataset(tmp_path / "flags", episodes=episodes)
    rows = represent.plausible_rows(ds, 10_000)
    assert len(rows) == 240 - 60 - 30
    assert not ds.gather("flipped", rows).any() and not ds.gather("escaped", rows).any()
    assert len(represent.plausible_rows(ds, 50)) == 50


def test_a_dataset_with_a_nan_state_and_a_diverging_learner_stop_with_a_clear_error(tmp_path):
    rng = np.random.default_rng(2)
    episodes = [corridor_episode(rng, 30) for _ in range(3)]
    episodes[1]["obs"][7, 2] = np.nan
    broken = write_dataset(tmp_path / "nan", episodes=episodes)
    with pytest.raises(ValueError, match=r"non-finite states \(obs dimensions \[2\]\)"):
        run(config(broken.root))
    # the loop's metrics: a non-finite loss of any seed stops the run (no NaN encoder is logged as a result)
    pending = [(4, {"temporal_loss": np.array([1.0, 2.0])}), (4, {"temporal_loss": np.array([1.0, np.nan])})]
    with pytest.raises(FloatingPointError, match=r"the learner diverged \(seed 8\): temporal_loss not finite"):
        represent._drain(pending, [7, 8])
    fine = represent._drain([(4, {"temporal_loss": np.array([1.0, 2.0])}), (2, {"temporal_loss": np.array([4.0, 5.0])})],
                            [7, 8])
    assert fine == {"temporal_loss": pytest.approx((2.0 + 3.0) / 2), "seed_7/temporal_loss": 2.0,
                    "seed_8/temporal_loss": 3.0}
