"""The explore phase: the motivation hooks, the recorded dataset, its coverage, and crash + resume."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcpi.algorithms import tqc
from gcpi.algorithms.intrinsic import e3b, motivation, normalizer, rnd
from gcpi.algorithms.intrinsic.e3b import E3BConfig
from gcpi.algorithms.intrinsic.rnd import RNDConfig
from gcpi.analysis.coverage import Coverage
from gcpi.data import Dataset
from gcpi.envs import EnvConfig
from gcpi.phases import explore
from gcpi.phases.context import MemoryContext
from gcpi.phases.online import OnlineConfig

SMALL_RND = RNDConfig(target_hidden=(32, 32), predictor_hidden=(32, 32), feature_dim=16)
SMALL_E3B = E3BConfig(hidden=(32,), feature_dim=8, inverse_hidden=(16,))


def _motivation(method, n_envs=3, obs_dim=4, act_dim=2):
    return motivation.init(jax.random.PRNGKey(0), method, obs_dim, act_dim, n_envs,
                           rnd_config=SMALL_RND, e3b_config=SMALL_E3B)


def _batch(rng, n=16, obs_dim=4, act_dim=2):
    return {"obs": jnp.asarray(rng.normal(size=(n, obs_dim)), jnp.float32),
            "action": jnp.asarray(rng.uniform(-1, 1, size=(n, act_dim)), jnp.float32),
            "next_obs": jnp.asarray(rng.normal(size=(n, obs_dim)), jnp.float32),
            "reward": jnp.asarray(rng.uniform(0.5, 2.0, size=n), jnp.float32),
            "done": jnp.zeros(n, jnp.float32)}


# -- the hooks ------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["rnd", "noveld", "e3b", "noveld_e3b"])
def test_on_batch_recomputes_lifelong_rewards_and_keeps_the_stored_e3b_bonus(method):
    rng = np.random.default_rng(0)
    m = _motivation(method)
    if m.rnd is not None:  # give the obs statistics something other than their initial values
        for _ in range(3):
            m, _ = motivation.observe(m, *(jnp.asarray(rng.normal(size=(3, 4)), jnp.float32) for _ in range(2)),
                                      jnp.zeros(3, bool), warm=True)
    batch = _batch(rng)
    new, out, metrics = motivation.on_batch(m, batch)
    if m.rnd is not None:  # the scale takes in the batch's novelties before the reward is formed
        nov_next = np.asarray(rnd.novelty(m.rnd, batch["next_obs"]), np.float64)
        nov_now = np.asarray(rnd.novelty(m.rnd, batch["obs"]), np.float64)
        decay = m.rnd.config.scale_decay
        average = (1 - decay) * nov_next.mean() / (1 - decay)  # the first update: the batch mean
        np.testing.assert_allclose(float(normalizer.average(new.rnd.reward_scale)), average, rtol=1e-5)
        lifelong = nov_next / average if method == "rnd" else np.maximum(nov_next - 0.5 * nov_now, 0) / average
    scale = float(normalizer.std(m.e3b.bonus_stats)) if m.e3b is not None else 1.0  # the raw bonus' running std
    if method in ("rnd", "noveld"):
        expected = lifelong
    elif method == "e3b":
        expected = np.asarray(batch["reward"]) / scale  # the stored raw episodic bonus, normalised
    else:
        expected = lifelong * np.asarray(batch["reward"]) / scale
    np.testing.assert_allclose(np.asarray(out["reward"]), np.asarray(expected), rtol=1e-5, atol=1e-7)
    if m.rnd is not None:  # the predictor trained on this batch: its MSE on it went down
        assert int(new.rnd.step) == 1
        before = float(jnp.mean(rnd.novelty(m.rnd, batch["next_obs"])))
        assert float(jnp.mean(rnd.novelty(new.rnd, batch["next_obs"]))) < before
        np.testing.assert_array_equal(np.asarray(new.rnd.target_params["Dense_0"]["kernel"]),
                                      np.asarray(m.rnd.target_params["Dense_0"]["kernel"]))
    if m.e3b is not None:
        assert int(new.e3b.step) == 1 and "inverse_loss" in metrics


def test_observe_stores_the_e3b_bonus_of_the_reached_state_and_resets_finished_episodes():
    """The stored bonus is the raw one of s' against C = lambda I + the episode's earlier states, its reset
    state included (unrewarded); the agent's reward is it over the bonuses' running std."""
    rng = np.random.default_rng(1)
    m = _motivation("e3b")
    phis, resets, bonuses = [], {}, []
    for t in range(5):
        obs, next_obs = (jnp.asarray(rng.normal(size=(3, 4)), jnp.float32) for _ in range(2))
        done = np.array([False, t == 2, False])
        if t in (0, 3):  # every env's first obs, and env 1's obs after its episode ended at t = 2
            resets[t] = np.asarray(e3b.embed(m.e3b, obs), np.float64)
        phi = np.asarray(e3b.embed(m.e3b, next_obs), np.float64)
        m, out = motivation.observe(m, obs, next_obs, jnp.asarray(done), warm=True)
        phis.append(phi)
        bonuses.append(np.asarray(out["stored"]))
        np.testing.assert_array_equal(out["stored"], out["e3b_bonus"])
        np.testing.assert_allclose(out["reward"], out["stored"] / float(normalizer.std(m.e3b.bonus_stats)),
                                   rtol=1e-6)
    phis = np.stack(phis)  # (T, N, d)

    def reference(env, t, start):
        earlier = [resets[start][env], *phis[start:t, env]]
        cov = 0.1 * np.eye(phis.shape[-1]) + sum(np.outer(p, p) for p in earlier)
        return phis[t, env] @ np.linalg.solve(cov, phis[t, env])

    for t in range(5):
        np.testing.assert_allclose(bonuses[t][0], reference(0, t, 0), rtol=2e-3)
        np.testing.assert_allclose(bonuses[t][1], reference(1, t, 3 if t >= 3 else 0), rtol=2e-3)


def test_observe_during_warm_up_moves_only_the_observation_statistics():
    m = _motivation("noveld")
    obs = jnp.full((3, 4), 2.0)
    new, out = motivation.observe(m, obs, obs + 1.0, jnp.zeros(3, bool), warm=False)
    assert float(new.rnd.obs_stats.count) > float(m.rnd.obs_stats.count)
    assert float(new.rnd.reward_scale.weight) == 0.0  # the scale moves only on the agent's batches
    assert "novelty" not in out and not np.asarray(out["reward"]).any()


# -- the phase ------------------------------------------------------------------------------------


def _config(method, total_steps=1200, n_envs=2, explore_options=None, **train):
    return explore.ExploreSections(
        env=EnvConfig(agent="point", max_episode_steps=250),
        train=OnlineConfig(total_steps=total_steps, n_envs=n_envs, learning_starts=300, utd=0.5, buffer_size=5000,
                           report_every=200, **train),
        tqc=tqc.TQCConfig(batch_size=32, hidden=(32, 32)),
        rnd=SMALL_RND,
        e3b=SMALL_E3B,
        explore=explore.ExploreConfig(method=method, plot_every=600, **(explore_options or {})),
    )


def _check_episodes_whole(ds: Dataset) -> None:
    for position in range(ds.n_episodes):
        ep = ds.episode(position)
        np.testing.assert_array_equal(ep["step"], np.arange(len(ep["step"])))
        np.testing.assert_array_equal(ep["obs"][1:], ep["next_obs"][:-1])  # one trajectory, no gap
        assert ep["truncated"][-1] or ep["terminated"][-1]
        assert not ep["truncated"][:-1].any()


@pytest.mark.parametrize("method", ["noveld_e3b", "random"])
def test_an_explore_run_records_every_step_in_whole_episodes_with_its_coverage(method):
    ctx = MemoryContext(seed=0, run_id=f"whole-{method}")
    metrics = explore.run(_config(method), ctx)
    ds = Dataset(explore.dataset_root(ctx))
    assert len(ds) == 1200
    _check_episodes_whole(ds)
    assert ds.manifest["run"]["method"] == method and ds.manifest["env"]["agent"] == "point"
    # the reported coverage is that of the recorded states, recomputed independently here
    cov = Coverage("umaze")
    cov.add(ds.gather("next_obs", np.arange(len(ds)))[:, :2], 0)
    assert metrics["explore/coverage"] == pytest.approx(cov.coverage())
    assert metrics["explore/cells_reached"] == cov.cells_reached() >= 1
    assert metrics["dataset/transitions"] == 1200
    names = {p.relative_to(ctx.workdir / "artifacts").as_posix() for p in ctx.artifacts}
    assert {"plots/visitation.png", "plots/density.png", "plots/coverage.png",
            "dataset/manifest.json", "dataset/location.json"} <= names
    # the logged dataset/ artifact (manifest + location.json) resolves to the data, as a later phase's will
    logged = Dataset(ctx.resolve(str(ctx.workdir / "artifacts" / "dataset")))
    assert logged.root == explore.dataset_root(ctx) and len(logged) == 1200
    (published,) = [d for d in ctx.datasets if d["final"]]  # snapshots with the plots, one final
    assert published["uri"] == f"datasets/{ctx.run_id}" and published["profile"]["n_transitions"] == 1200
    assert published["schema"]["obs"] == ("float32", (4,))
    if method != "random":
        assert metrics["intrinsic/e3b_bonus"] > 0 and "train/rnd_loss" in metrics
        assert "final_agent" in ctx.models


class Crash(Exception):
    pass


class CrashingContext(MemoryContext):
    """Raises once: at the first report at or after ``crash_at`` (a run that dies between checkpoints),
    or, with ``in_checkpoint``, in the first checkpoint save at or after it (after the dataset was sealed
    for it, before the checkpoint exists)."""

    def __init__(self, crash_at, in_checkpoint=False, **kwargs):
        super().__init__(**kwargs)
        self.crash_at, self.in_checkpoint = crash_at, in_checkpoint

    def _maybe_crash(self, step):
        if self.crash_at is not None and step >= self.crash_at:
            self.crash_at = None
            raise Crash(step)

    def report(self, metrics, step):
        super().report(metrics, step)
        if not self.in_checkpoint:
            self._maybe_crash(step)

    def save_checkpoint(self, state, step):
        if self.in_checkpoint:
            self._maybe_crash(step)
        super().save_checkpoint(state, step)


def _check_resumed(ctx, total):
    """The dataset after a resume: ``total`` transitions, whole episodes, none twice; coverage of it reported."""
    ds = Dataset(explore.dataset_root(ctx))
    assert len(ds) == total
    _check_episodes_whole(ds)
    rows = np.concatenate([ds.gather(k, np.arange(len(ds))) for k in ("obs", "next_obs")], axis=1)
    assert len(np.unique(rows, axis=0)) == len(ds)  # no transition twice
    cov = Coverage("umaze")
    cov.add(ds.gather("next_obs", np.arange(len(ds)))[:, :2], 0)
    last = [m for s, m in ctx.reports if "explore/coverage" in m and s == total][-1]
    assert last["explore/coverage"] == pytest.approx(cov.coverage())
    assert last["dataset/transitions"] == total
    return ds


def test_a_crashed_run_resumes_the_same_dataset_with_no_gap_and_no_duplicate():
    config = _config("rnd", total_steps=1500, n_envs=1, checkpoint_every=400)
    whole = MemoryContext(seed=3, run_id="uninterrupted")
    explore.run(config, whole)
    reference = Dataset(explore.dataset_root(whole))

    ctx = CrashingContext(crash_at=1000, seed=3, run_id="crashed")
    with pytest.raises(Crash):
        explore.run(config, ctx)
    assert ctx.checkpoints[-1][0] == 800
    explore.run(config, ctx)  # the resume: same context, its last checkpoint
    ds = _check_resumed(ctx, 1500)
    # up to the checkpoint the data is the uninterrupted run's, step for step
    for k in ("obs", "action", "next_obs"):
        np.testing.assert_array_equal(ds.gather(k, np.arange(800)), reference.gather(k, np.arange(800)))
    # the episode running at the checkpoint was cut there (800 = 3 x 250 + 50), then a fresh one began
    assert list(ds.episode_lengths[:5]) == [250, 250, 250, 50, 250]


def test_a_crash_after_sealing_for_a_checkpoint_rolls_back_the_shards_sealed_since_the_last_one():
    # two envs, 100-row shards: several shards are sealed between checkpoints, and the crash comes after
    # the dataset was sealed for the checkpoint at 800, before that checkpoint was saved
    config = _config("e3b", total_steps=1200, n_envs=2, explore_options={"shard_size": 100}, checkpoint_every=400)
    ctx = CrashingContext(crash_at=800, in_checkpoint=True, seed=4, run_id="sealed")
    with pytest.raises(Crash):
        explore.run(config, ctx)
    assert [s for s, _ in ctx.checkpoints] == [400]
    root = explore.dataset_root(ctx)
    assert len(Dataset(root)) > ctx.checkpoints[-1][1]["dataset"]["transitions"]  # shards beyond the checkpoint
    explore.run(config, ctx)
    _check_resumed(ctx, 1200)


def test_a_crash_before_the_first_checkpoint_starts_the_dataset_again():
    config = _config("random", total_steps=600, n_envs=1, checkpoint_every=400)
    ctx = CrashingContext(crash_at=300, seed=5, run_id="early")
    with pytest.raises(Crash):
        explore.run(config, ctx)
    assert not ctx.checkpoints and (explore.dataset_root(ctx) / "manifest.json").exists()
    explore.run(config, ctx)
    _check_resumed(ctx, 600)
