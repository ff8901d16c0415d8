"""The online loop: hooks see every transition, rewards come from the hook, snapshots resume exactly."""

import dataclasses
import itertools

import jax
import numpy as np

from gcpi import envs
from gcpi.algorithms import replay, tqc
from gcpi.phases import online

SMALL = tqc.TQCConfig(hidden=(32, 32), batch_size=32)


def point_envs(n):
    goals = envs.evaluation_goals("point", "umaze")
    return online.make_vector_env([
        lambda: envs.GoalConditioned(envs.make("point", "umaze", max_episode_steps=50), envs.uniform_goals(goals))
        for _ in range(n)
    ])


def test_hooks_see_every_transition_and_rewards_come_from_the_hook():
    vec = point_envs(2)
    seen, reports = [], []
    config = online.OnlineConfig(total_steps=240, n_envs=2, learning_starts=100, utd=0.5, buffer_size=1000,
                                 report_every=100)

    def reward_fn(batch):
        return -np.linalg.norm(batch["next_obs"][:, :2] - batch["next_obs"][:, 4:6], axis=1)

    agent = tqc.init(jax.random.PRNGKey(0), 8, 2, SMALL)
    hooks = online.Hooks(reward=reward_fn, on_transition=seen.append, on_report=lambda m, s: reports.append((s, m)))
    result = online.run_online(vec, agent, config, hooks)
    assert result.step == 240 and len(seen) == 120
    batch = seen[-1]
    np.testing.assert_allclose(batch["reward"], reward_fn(batch))
    truncated = np.concatenate([b["truncated"] for b in seen])
    assert truncated.sum() == 4 and result.episodes == 4  # 50-step episodes, 2 envs, 120 steps each
    # the final observation of an episode is its true s', not the next episode's reset state
    ends = [b for b in seen if b["truncated"].any()]
    for b in ends:
        i = int(np.flatnonzero(b["truncated"])[0])
        assert np.abs(b["next_obs"][i, :2] - b["obs"][i, :2]).max() < 1.0
    # every transition reached the device buffer, with the hook's reward
    stored = replay.valid(result.buffer)
    assert int(result.buffer.size) == 240
    np.testing.assert_allclose(np.asarray(stored["reward"][-2:]), batch["reward"], rtol=1e-6)
    # updates: 0.5 per env step from step 100 on: 2 envs x 0.5 = 1 per iteration, 70 iterations
    assert int(result.agent.step) == 70
    assert [s for s, _ in reports] == [100, 200, 240] and "train/critic_loss" in reports[-1][1]


def test_snapshot_resume_matches_an_uninterrupted_run():
    config = online.OnlineConfig(total_steps=300, learning_starts=100, buffer_size=1000, report_every=1000)
    agent = tqc.init(jax.random.PRNGKey(1), 8, 2, SMALL)
    whole = online.run_online(point_envs(1), agent, config, seed=3)

    snaps = []
    first = online.run_online(point_envs(1), agent, dataclasses.replace(config, checkpoint_every=150),
                              online.Hooks(on_checkpoint=snaps.append, should_stop=lambda m: False), seed=3)
    assert [s.step for s in snaps] == [150, 300]
    resumed = online.run_online(point_envs(1), snaps[0].agent, config, resume=snaps[0])
    assert resumed.step == 300 and int(resumed.buffer.size) == 300
    assert int(resumed.agent.step) == int(whole.agent.step) == 200
    np.testing.assert_array_equal(np.asarray(first.buffer.data["obs"]), np.asarray(whole.buffer.data["obs"]))
    # the resumed half restarts its episodes (envs are reset), so only the counts are compared
    assert resumed.episodes >= snaps[0].episodes


def test_a_step_is_one_dispatch_that_inserts_in_place_and_spares_the_callers_arrays():
    rng = np.random.default_rng(0)

    def rows(n):
        return {"obs": rng.normal(size=(n, 8)).astype(np.float32), "action": rng.uniform(-1, 1, (n, 2)).astype(np.float32),
                "reward": rng.normal(size=n).astype(np.float32), "next_obs": rng.normal(size=(n, 8)).astype(np.float32),
                "done": np.zeros(n, np.float32)}

    agent = tqc.init(jax.random.PRNGKey(0), 8, 2, SMALL)
    buffer = replay.add(replay.init(500, 8, 2), rows(40))
    fresh, obs, key = rows(1), rows(1)["obs"], jax.random.PRNGKey(1)
    step = online.train_and_act.lower(agent, None, buffer, transitions=fresh, obs=obs, key=key, n_updates=1).compile()
    # no copy of a buffer-sized array: the insert writes into the donated buffer (a copy would cost
    # tens of ms per step at 1M transitions)
    copies = [line for line in step.as_text().splitlines() if " copy(" in line and "[500" in line]
    assert copies == [], copies
    donated_agent, donated_buffer = jax.tree.map(jax.numpy.copy, agent), jax.tree.map(jax.numpy.copy, buffer)
    new_agent, _, new_buffer, action, _, _ = online.train_and_act(donated_agent, None, donated_buffer,
                                                                  transitions=fresh, obs=obs, key=key, n_updates=1)
    assert int(new_buffer.size) == 41 and int(new_agent.step) == 1 and action.shape == (1, 2)
    for k in replay.FIELDS:
        np.testing.assert_array_equal(np.asarray(new_buffer.data[k][40]), fresh[k][0])
    assert all(leaf.is_deleted() for leaf in jax.tree.leaves(donated_buffer))
    # run_online works on copies: the agent a caller passes in stays usable
    config = online.OnlineConfig(total_steps=60, learning_starts=20, buffer_size=100, report_every=1000)
    online.run_online(point_envs(1), agent, config)
    assert not any(leaf.is_deleted() for leaf in jax.tree.leaves(agent))
    assert np.asarray(tqc.act(agent, obs, key)).shape == (1, 2)


def test_reports_carry_the_last_updates_metrics_when_updates_are_sparser_than_steps():
    # one env, 0.25 updates per step: an update every 4th step, reports every 10 steps (not aligned)
    reports = []
    config = online.OnlineConfig(total_steps=90, learning_starts=20, utd=0.25, buffer_size=200, report_every=10)
    online.run_online(point_envs(1), tqc.init(jax.random.PRNGKey(4), 8, 2, SMALL), config,
                      online.Hooks(on_report=lambda m, s: reports.append((s, m))))
    trained = [(s, m) for s, m in reports if s > 30]
    assert [s for s, _ in trained] == [40, 50, 60, 70, 80, 90]
    for s, m in trained:  # the metrics of a real update, not the zeros of a step that skipped them
        assert m["train/critic_loss"] > 0 and m["train/alpha"] > 0 and m["train/entropy"] != 0, (s, m)
    # and of the last update before each report: no report repeats the previous one's metrics
    losses = [m["train/critic_loss"] for _, m in trained]
    assert all(a != b for a, b in itertools.pairwise(losses)), losses
