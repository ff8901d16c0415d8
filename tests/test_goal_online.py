"""The goal phase's online representation reward (gcpi.phases.goal_online; thesis 4.2): one fused step is the
represent phase's own update on the batch's transitions and then the reward in the updated encoder (against
numpy), figure 4.6's distance by hand, the config's ignored keys, and a goal run that learns its encoder,
reports figure 4.6, logs its plot and resumes with the encoder it had."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from np_reference import np_mlp
from test_goal import corridor, goal_config  # noqa: F401 (a fixture)

from gcpi.algorithms.representation import inverse_dynamics, simclr
from gcpi.algorithms.representation.configs import EncoderConfig, InverseDynamicsConfig, SimCLRConfig
from gcpi.envs import EnvConfig
from gcpi.phases import goal, goal_online
from gcpi.phases.context import MemoryContext

STATE_DIM, ACT_DIM = 4, 2
SMALL_ENCODER = EncoderConfig(hidden=(16, 16), z_dim=3)


def online(method, tanh=False, seed=0):
    env = EnvConfig(agent="point", maze="umaze")
    return goal_online.init(method, jax.random.PRNGKey(seed), STATE_DIM, ACT_DIM,
                            dataclasses.replace(SMALL_ENCODER, tanh=tanh),
                            SimCLRConfig(projection_hidden=(8,), projection_dim=4, temperature=0.5),
                            InverseDynamicsConfig(head_hidden=(8,)), env.goal_state(0.0, 0.0),
                            env.evaluation_goals())


def transitions(n=24, seed=1):
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(n, STATE_DIM)).astype(np.float32)
    s_next = (s + 0.1 * rng.normal(size=s.shape)).astype(np.float32)
    g = rng.normal(size=(n, STATE_DIM)).astype(np.float32)
    action = rng.uniform(-1, 1, size=(n, ACT_DIM)).astype(np.float32)
    return {"obs": jnp.asarray(np.concatenate([s, g], 1)), "next_obs": jnp.asarray(np.concatenate([s_next, g], 1)),
            "action": jnp.asarray(action), "reward": jnp.zeros(n), "done": jnp.zeros(n)}, (s, s_next, g, action)


def np_encode(params, x, tanh=False):
    y = np_mlp(params.net, (np.asarray(x, np.float64) - np.asarray(params.mean)) / np.asarray(params.std))
    return np.tanh(y) if tanh else y


@pytest.mark.parametrize("rule", ["squared", "distance", "tldr"])
@pytest.mark.parametrize("method", ["simclr", "inverse_dynamics"])
def test_one_step_is_the_learners_own_update_then_the_reward_in_the_updated_encoder(method, rule):
    aux = online(method)
    batch, (s, s_next, g, action) = transitions()
    new, rewarded, metrics = jax.jit(goal_online.reward_step, static_argnames=("state_dim", "rule"))(
        aux, batch, state_dim=STATE_DIM, rule=rule)
    if method == "simclr":  # the represent phase's update on the batch's (s_t, s_t+1), unchanged
        expected, _ = simclr.update(aux.learner, {"anchor": s, "positive": s_next})
        assert {"simclr_loss", "simclr_positive_similarity"} <= set(metrics)
    else:
        expected, _ = inverse_dynamics.update(aux.learner, {"obs": s, "action": action, "next_obs": s_next})
        assert "inverse_loss" in metrics
    for got, want in zip(jax.tree.leaves(new.learner), jax.tree.leaves(expected), strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-6)
    assert int(new.learner.step) == 1
    z, z_next, z_goal = (np_encode(new.learner.encoder, x) for x in (s, s_next, g))
    if rule == "squared":
        want = -np.sum((z_next - z_goal) ** 2, axis=1)
    elif rule == "distance":
        want = -np.linalg.norm(z_next - z_goal, axis=1)
    else:
        want = np.linalg.norm(z_goal - z, axis=1) - np.linalg.norm(z_goal - z_next, axis=1)
    np.testing.assert_allclose(np.asarray(rewarded["reward"]), want, rtol=1e-4, atol=1e-5)
    # the updated encoder, not the one before: the rewards differ from the old encoder's
    old = -np.sum((np_encode(aux.learner.encoder, s_next) - np_encode(aux.learner.encoder, g)) ** 2, axis=1)
    assert rule != "squared" or not np.allclose(old, want, rtol=1e-6)
    host = goal_online.host_reward(new.learner.encoder, s, s_next, g, rule=rule)
    np.testing.assert_allclose(np.asarray(host), want, rtol=1e-4, atol=1e-5)


def test_figure_4_6s_distance_is_the_mean_from_the_start_to_the_goals():
    aux = online("simclr", tanh=True)
    refs = np.asarray(aux.references)
    assert refs.shape == (8, STATE_DIM) and np.allclose(refs[0, :2], 0.0)
    z = np_encode(aux.learner.encoder, refs, tanh=True)
    want = np.mean(np.linalg.norm(z[1:] - z[0], axis=1))
    got = goal_online.start_goal_distance(aux.learner.encoder, aux.references)
    np.testing.assert_allclose(float(got), want, rtol=1e-5)


def test_an_unknown_online_method_is_refused():
    with pytest.raises(ValueError, match="no online representation 'temporal_distance'"):
        online("temporal_distance")


def test_the_online_sections_are_read_by_the_online_rewards_only():
    frozen = goal.ignored(goal.GoalSections())
    assert {"encoder", "simclr", "inverse_dynamics"} <= set(frozen)
    mine = goal.ignored(goal.GoalSections(goal=goal.GoalConfig(reward="simclr", goals="eval_goals")))
    assert "simclr" not in mine and "encoder" not in mine
    assert {"inverse_dynamics", "simclr.batch_size", "simclr.max_k", "goal.encoder", "data"} <= set(mine)
    inverse = goal.ignored(goal.GoalSections(goal=goal.GoalConfig(reward="inverse_dynamics", goals="eval_goals")))
    assert {"simclr", "inverse_dynamics.batch_size"} <= set(inverse) and "inverse_dynamics" not in inverse
    assert goal.required_keys(goal.GoalSections(goal=goal.GoalConfig(reward="simclr", goals="eval_goals"))) == ()


def online_config(ds, encoder_dir, method="simclr", **sections):
    base = goal_config(ds, encoder_dir, goal={"reward": method, "goals": "eval_goals", "encoder": ""},
                       data={"dataset": ""}, **sections)
    return dataclasses.replace(base, encoder=SMALL_ENCODER,
                               simclr=SimCLRConfig(projection_hidden=(16,), projection_dim=8, temperature=0.1))


def test_a_run_learns_its_encoder_reports_figure_4_6_and_resumes_with_it(corridor):  # noqa: F811
    ds, encoder_dir = corridor
    config = online_config(ds, encoder_dir, train={"total_steps": 600, "checkpoint_every": 300})
    whole = MemoryContext(seed=2)
    metrics = goal.run(config, whole)
    reports = [m for _, m in whole.reports if "train/simclr_loss" in m]
    assert len(reports) >= 5 and all(m["train/repr_start_goal_distance"] > 0 for m in reports)
    assert reports[-1]["train/simclr_loss"] < reports[0]["train/simclr_loss"]  # it learns on the buffer
    assert "eval/success" in metrics
    assert {"figures/representation_growth.png", "figures/representation_growth.csv"} <= {
        f"{p.parent.name}/{p.name}" for p in whole.artifacts}
    saved_step, saved = whole.checkpoints[0]
    learned = int(np.asarray(saved["online_encoder"]["step"]))
    assert saved_step == 300 and learned > 0 and len(saved["growth"]) >= 1
    resumed = MemoryContext(seed=2)
    resumed.checkpoints = [whole.checkpoints[0]]
    goal.run(config, resumed)
    after = resumed.checkpoints[-1][1]
    assert int(np.asarray(after["online_encoder"]["step"])) == int(
        np.asarray(whole.checkpoints[-1][1]["online_encoder"]["step"])) > learned  # the update count goes on
    assert np.asarray(after["growth"])[0, 0] == np.asarray(saved["growth"])[0, 0]  # the history before it kept
    fresh = MemoryContext(seed=2)
    fresh.checkpoints = [(saved_step, {**saved, "online_encoder": goal_online.state_dict(
        goal.device_reward(config, goal.Inputs(), 2)[1])})]
    goal.run(config, fresh)  # a restore that put back a fresh encoder would differ from the resumed run's
    moved = jax.tree.leaves(jax.tree.map(lambda a, b: np.abs(np.asarray(a) - np.asarray(b)).max(),
                                         after["online_encoder"]["encoder"]["net"],
                                         fresh.checkpoints[-1][1]["online_encoder"]["encoder"]["net"]))
    assert max(moved) > 0


def test_an_inverse_dynamics_run_reports_its_loss(corridor):  # noqa: F811
    ds, encoder_dir = corridor
    ctx = MemoryContext(seed=0)
    goal.run(online_config(ds, encoder_dir, "inverse_dynamics", train={"total_steps": 240}), ctx)
    assert any("train/inverse_loss" in m and "train/repr_start_goal_distance" in m for _, m in ctx.reports)


def test_with_repr_every_the_encoder_learns_on_every_nth_batch_and_rewards_in_it_on_all():
    aux = online("simclr")
    batch, (_, s_next, g, _) = transitions()
    step = jax.jit(goal_online.reward_step, static_argnames=("state_dim", "rule", "every"))
    first, _, trained = step(aux, batch, state_dim=STATE_DIM, rule="squared", every=3)
    second, rewarded, kept = step(first, batch, state_dim=STATE_DIM, rule="squared", every=3)
    assert int(first.learner.step) == int(second.learner.step) == 1 and int(second.batches) == 2
    for got, want in zip(jax.tree.leaves(second.learner), jax.tree.leaves(first.learner), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))  # the skipping batch keeps the encoder
    assert float(kept["simclr_loss"]) == float(trained["simclr_loss"])  # and reports the last update's loss
    z_next, z_goal = (np_encode(second.learner.encoder, x) for x in (s_next, g))
    np.testing.assert_allclose(np.asarray(rewarded["reward"]), -np.sum((z_next - z_goal) ** 2, axis=1), rtol=1e-4,
                               atol=1e-5)
    third, _, _ = step(second, batch, state_dim=STATE_DIM, rule="squared", every=3)
    fourth, _, _ = step(third, batch, state_dim=STATE_DIM, rule="squared", every=3)
    assert int(third.learner.step) == 1 and int(fourth.learner.step) == 2  # batches 0 and 3 learn
    restored = goal_online.restore(online("simclr"), goal_online.state_dict(fourth))
    for got, want in zip(jax.tree.leaves(restored), jax.tree.leaves(fourth), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
