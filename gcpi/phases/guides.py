"""Subgoal guides for the goal phase (thesis 5.3.3): what the agent is conditioned on on its way to a goal.

* :class:`TrajectoryGuide`: for a goal, the dataset state nearest to it in the encoder's space, that
  state's episode cut there, every n-th state of it, pruned (:mod:`gcpi.algorithms.subgoals`); the goal
  itself is appended as the last subgoal when it is not the cut state (an evaluation goal). The agent
  starts at the second subgoal and switches by the thesis' rule. Plans of the evaluation goals are
  computed once; a training goal's plan at the reset that draws it (one batched nearest-neighbour
  search over the dataset on the device).
* :class:`PolicyGuide`: a high-level policy pi(sg | s, g) pre-trained on (state, goal, subgoal) tuples
  of the dataset (:mod:`gcpi.algorithms.high_level`) gives a subgoal every step.

Only states of *followable* episodes are searched and used (:func:`followable_rows`): an episode that
escaped through a wall or turned over would guide the agent through the wall.

A guide's view is stateful per env (the plan and the current subgoal of each); it costs one extra
device dispatch per env step (the encoder on the new states and the switching rule), and a plan one
search per reset.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from gcpi.algorithms import high_level, subgoals
from gcpi.algorithms.representation.encoder import EncoderParams, encode
from gcpi.data.store import Dataset
from gcpi.envs import EnvConfig
from gcpi.phases.context import RunContext
from gcpi.phases.evaluation import Policy, scale_action
from gcpi.phases.goal import GoalSections

if TYPE_CHECKING:  # the goal run imports this module: its inputs' type only for the annotation
    from gcpi.phases.goal_run import Inputs

ENCODE_CHUNK = 65_536
"""Dataset states encoded per device call (a fixed shape: one compile)."""

TEST_BATCHES_PER_POINT = 16
"""Test batches behind each point of the high-level policy's loss curve (the last point uses all): at the
thesis' 5M test tuples the whole test set every point would cost five times the training."""


def followable_rows(ds: Dataset) -> np.ndarray:
    """Rows of the episodes that never escaped through a wall nor turned over; if there is none, the rows
    that did not themselves; if none, all."""
    every = np.arange(len(ds))
    bad = np.zeros(len(ds), bool)
    for flag in ("escaped", "flipped"):
        if flag in ds.fields:
            bad |= ds.gather(flag, every).astype(bool)
    if not bad.any():
        return every
    bad_episode = np.zeros(ds.n_episodes, bool)
    bad_episode[np.unique(ds.episode_of(every[bad]))] = True
    whole = every[~bad_episode[ds.episode_of(every)]]
    return whole if len(whole) else (every[~bad] if not bad.all() else every)


@jax.jit
def _encode(params: EncoderParams, states: jax.Array) -> jax.Array:
    return encode(params, states)


def encode_rows(ds: Dataset, params: EncoderParams, rows: np.ndarray) -> jax.Array:
    """``f`` of the dataset states ``rows`` on the device, in chunks of one shape: ``(len(rows), z_dim)``."""
    out = []
    for start in range(0, len(rows), ENCODE_CHUNK):
        part = ds.gather("obs", rows[start:start + ENCODE_CHUNK])
        padded = np.zeros((ENCODE_CHUNK, part.shape[1]), np.float32)
        padded[: len(part)] = part
        out.append(_encode(params, padded)[: len(part)])
    return jnp.concatenate(out) if out else jnp.zeros((0, int(params.net[f"Dense_{len(params.net) - 1}"]["bias"].shape[0])))


@jax.jit
def _prune_batch(z: jax.Array, valid: jax.Array) -> jax.Array:
    return jax.vmap(subgoals.prune)(z, valid)  # (B, K)


@jax.jit
def _advance(params: EncoderParams, z_subgoals: jax.Array, index: jax.Array, count: jax.Array,
             states: jax.Array) -> jax.Array:
    return subgoals.advance(encode(params, states), z_subgoals, index, count)  # (B,)


class Guide(Protocol):
    """What the goal phase asks of a guide."""

    def view(self, state_dim: int, retarget: Callable[[np.ndarray], None] | None = None
             ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]: ...

    def state_dict(self) -> dict[str, Any]: ...


class TrajectoryGuide:
    """Subgoals along the nearest dataset trajectory (thesis 5.3.3, steps 1-5) and the switching rule."""

    def __init__(self, ds: Dataset, rows: np.ndarray, params: EncoderParams, every: int) -> None:
        self.ds, self.rows, self.params, self.every = ds, rows, params, every
        self.index = subgoals.NearestNeighbours(encode_rows(ds, params, rows))
        longest = int(ds.episode_lengths.max()) if ds.n_episodes else 1
        self.k = math.ceil(longest / every) + 2  # the grid, the cut state, the goal
        self._plans: dict[bytes, tuple[np.ndarray, np.ndarray, int, int]] = {}

    def precompute(self, goals: np.ndarray) -> None:
        """Plan ``goals`` once (the evaluation goals); later plans of them are looked up."""
        states, z, count, cut = self._plan(np.asarray(goals, np.float32))
        for i, goal in enumerate(np.asarray(goals, np.float32)):
            self._plans[goal.tobytes()] = (states[i], z[i], int(count[i]), int(cut[i]))

    def plan(self, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(subgoals (B, K, D), their z (B, K, z_dim), count (B,))`` for ``goals`` (B, D); kept subgoals first."""
        goals = np.asarray(goals, np.float32)
        known = [self._plans.get(g.tobytes()) for g in goals]
        if all(p is not None for p in known):
            return (np.stack([p[0] for p in known]), np.stack([p[1] for p in known]),
                    np.array([p[2] for p in known], np.int32))
        states, z, count, _ = self._plan(goals)
        return states, z, count

    def _plan(self, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        b, d = goals.shape
        nearest, _ = self.index(np.asarray(_encode(self.params, goals)))
        cut = self.rows[nearest]  # (B,) the dataset rows nearest to the goals
        starts = self.ds.episode_starts[self.ds.episode_of(cut)]
        states = np.zeros((b, self.k, d), np.float32)
        valid = np.zeros((b, self.k), bool)
        for i in range(b):  # a loop over goals (a reset's few), never over states
            rows = subgoals.candidates(int(starts[i]), int(cut[i]), self.every)
            path = self.ds.gather("obs", rows)
            if not np.array_equal(path[-1], goals[i]):
                path = np.concatenate([path, goals[i][None]])
            states[i, : len(path)], valid[i, : len(path)] = path, True
        z = np.asarray(_encode(self.params, states.reshape(-1, d))).reshape(b, self.k, -1)
        keep = np.asarray(_prune_batch(z, valid))
        order = np.argsort(~keep, axis=1, kind="stable")  # kept first, in trajectory order
        take = np.arange(b)[:, None]
        return states[take, order], z[take, order], keep.sum(axis=1).astype(np.int32), cut

    def explain(self, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x, y of the trajectory chosen for ``goal`` (up to its cut) and of its pruned subgoals."""
        states, _, count, cut = self._plan(np.asarray(goal, np.float32)[None])
        start = int(self.ds.episode_starts[self.ds.episode_of(cut)][0])
        trajectory = self.ds.xy(np.arange(start, int(cut[0]) + 1))
        return trajectory, states[0, : int(count[0]), :2]

    def view(self, state_dim: int, retarget: Callable[[np.ndarray], None] | None = None
             ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """A fresh per-env view: a plan at each start, the switching rule every step (see module doc)."""
        held: dict[str, np.ndarray] = {}

        def view(obs: np.ndarray, started: np.ndarray) -> np.ndarray:
            if not held:
                n = len(obs)
                held.update(subgoals=np.zeros((n, self.k, state_dim), np.float32),
                            z=np.zeros((n, self.k, self.index.dim), np.float32),
                            count=np.ones(n, np.int32), index=np.zeros(n, np.int32))
            if started.any():
                sg, z, count = self.plan(obs[started, state_dim:])
                held["subgoals"][started], held["z"][started], held["count"][started] = sg, z, count
                held["index"][started] = np.asarray(subgoals.first_subgoal(count))
            held["index"] = np.array(_advance(self.params, held["z"], held["index"], held["count"],
                                              obs[:, :state_dim]), np.int32)
            current = held["subgoals"][np.arange(len(obs)), held["index"]]
            return _with_goal(obs, current, state_dim, retarget)

        return view

    def state_dict(self) -> dict[str, Any]:
        return {}


class PolicyGuide:
    """A pre-trained high-level policy gives the agent a subgoal every step (thesis 5.3.3, figure 5.35)."""

    def __init__(self, state: high_level.HighLevelState) -> None:
        self.state = state

    def view(self, state_dim: int, retarget: Callable[[np.ndarray], None] | None = None
             ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """A fresh per-env view: each env's episode goal kept at its start, a subgoal predicted every step."""
        held: dict[str, np.ndarray] = {}

        def view(obs: np.ndarray, started: np.ndarray) -> np.ndarray:
            if not held:
                held["goal"] = np.array(obs[:, state_dim:], np.float32)
            held["goal"][started] = obs[started, state_dim:]
            current = np.asarray(high_level.predict_jit(self.state, obs[:, :state_dim], held["goal"]))
            return _with_goal(obs, current, state_dim, retarget)

        return view

    def state_dict(self) -> dict[str, Any]:
        return {"high_level": high_level.to_state_dict(self.state)}


def _with_goal(obs: np.ndarray, goal: np.ndarray, state_dim: int,
               retarget: Callable[[np.ndarray], None] | None) -> np.ndarray:
    """``obs`` with its goal half replaced; the envs retargeted so the next transition carries it."""
    if retarget is not None:
        retarget(goal)
    out = np.array(obs, np.float32)
    out[:, state_dim:] = goal
    return out


def guided(guide: Guide, policy: Policy, state_dim: int) -> Policy:
    """``policy`` acting on the guide's subgoals; one call of it is one step of every env (a fresh
    guided policy per evaluation: the first call starts every episode)."""
    view = guide.view(state_dim)
    first = [True]

    def act(obs: np.ndarray) -> np.ndarray:
        started = np.full(len(obs), first[0])
        first[0] = False
        return policy(view(obs, started))

    return act


def training_view(guide: Guide, envs: gym.vector.VectorEnv, state_dim: int
                  ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The loop's view hook: the guide's subgoals, each env retargeted onto its current one."""
    return guide.view(state_dim, retarget=lambda goals: envs.set_attr("goal", list(goals)))


def rollout(env_cfg: EnvConfig, policy: Policy, goal: np.ndarray, seed: int = 0) -> np.ndarray:
    """x, y of one episode of ``policy`` towards ``goal`` (start included): ``(T + 1, 2)``."""
    env = env_cfg.make().unwrapped
    try:
        state, _ = env.reset(seed=seed)
        path = [state[:2].copy()]
        for _ in range(env_cfg.max_episode_steps):
            action = policy(np.concatenate([state, goal]).astype(np.float32)[None])[0]
            state, *_ = env.step(scale_action(action, env.action_space))
            path.append(state[:2].copy())
        return np.stack(path)
    finally:
        env.close()


# -- the high-level policy's pre-training ---------------------------------------------------------------


def _tuple_batch(key: jax.Array, obs: jax.Array, z: jax.Array, goal_rows: jax.Array, episode_start: jax.Array,
                 *, every: int, k: int, size: int, position_dims: int, rest: bool) -> dict[str, jax.Array]:
    """``size`` (state, goal, subgoal) tuples: a goal row g, a state row s in g's episode up to g, and the
    first subgoal of g's pruned trajectory after s (g itself when none is)."""
    k_goal, k_state = jax.random.split(key)
    g = goal_rows[jax.random.randint(k_goal, (size,), 0, goal_rows.shape[0])]  # (S,)
    start = episode_start[g]  # (S,)
    s = start + jnp.floor(jax.random.uniform(k_state, (size,)) * (g - start + 1)).astype(g.dtype)  # (S,) in [start, g]
    grid = start[:, None] + every * jnp.arange(k, dtype=g.dtype)[None]  # (S, K) candidates
    on_grid = jnp.sum(grid < g[:, None], axis=1)  # (S,) grid points before the cut
    rows = jnp.where(jnp.arange(k)[None] < on_grid[:, None], grid, g[:, None])  # (S, K): grid then g
    valid = jnp.arange(k)[None] <= on_grid[:, None]  # (S, K)
    keep = jax.vmap(subgoals.prune)(z[rows], valid)  # (S, K)
    ahead = keep & (rows > s[:, None])  # (S, K) kept subgoals after the state
    first = jnp.where(ahead.any(axis=1), jnp.argmax(ahead, axis=1), on_grid)  # (S,) g when none is ahead
    goal = obs[g]
    if rest:
        goal = goal.at[:, position_dims:].set(0.0)
    subgoal = obs[rows[jnp.arange(size), first]]  # (S, D)
    # the goal itself as the last subgoal, as the trajectory guide appends it (at rest, it is not obs[g])
    subgoal = jnp.where((first == on_grid)[:, None], goal, subgoal)
    return {"state": obs[s], "goal": goal, "subgoal": subgoal}


def pretrain_high_level(ds: Dataset, rows: np.ndarray, params: EncoderParams, config: high_level.HighLevelConfig,
                        every: int, agent: str, rest: bool, seed: int) -> tuple[high_level.HighLevelState, list]:
    """Pre-train the high-level policy on tuples of the followable episodes (thesis 5.3.3, eq. 5.6): every
    tenth followable episode is held out for the test loss; ``-> (state, [(update, train, test)])``."""
    from gcpi.envs import POSITION_DIMS

    every_row = np.arange(len(ds))
    obs = jnp.asarray(ds.gather("obs", every_row))
    z = encode_rows(ds, params, every_row)
    episode_start = jnp.asarray(ds.episode_starts[ds.episode_of(every_row)])
    episode = ds.episode_of(rows)
    held_out = (np.unique(episode).searchsorted(episode) % 10) == 9
    train_rows, test_rows = rows[~held_out], rows[held_out] if held_out.any() else rows[~held_out]
    longest = int(ds.episode_lengths.max())
    batch = jax.jit(partial(_tuple_batch, every=every, k=math.ceil(longest / every) + 1, size=config.batch_size,
                            position_dims=POSITION_DIMS[agent], rest=rest))
    states = np.asarray(obs)
    state = high_level.init(jax.random.PRNGKey(seed + 104_729), obs.shape[1], states.mean(0), states.std(0), config)
    updates = max(1, config.epochs * config.train_tuples // config.batch_size)
    test_batches = config.test_tuples // config.batch_size  # 0: no test loss
    train_goals, test_goals = jnp.asarray(train_rows), jnp.asarray(test_rows)

    def test_loss(n_batches: int) -> float:
        """The loss on the first ``n_batches`` batches of the fixed test set (NaN for none)."""
        losses = [high_level.evaluate(state, batch(jax.random.PRNGKey(seed * 7 + i), obs, z, test_goals, episode_start))
                  for i in range(n_batches)]
        return float(np.mean(np.asarray(losses))) if losses else float("nan")

    key = jax.random.PRNGKey(seed + 15_485_863)
    curve, window = [], []
    every_report = max(1, updates // 50)
    for u in range(1, updates + 1):  # fresh tuples every batch: an epoch is train_tuples of them, not a fixed set
        key, k_batch = jax.random.split(key)
        state, metrics = high_level.update(state, batch(k_batch, obs, z, train_goals, episode_start))
        window.append(metrics["loss"])
        if u % every_report == 0 or u == updates:
            # the curve's points on the first TEST_BATCHES_PER_POINT test batches, the last on all of them
            n_test = test_batches if u == updates else min(test_batches, TEST_BATCHES_PER_POINT)
            curve.append((u, float(np.mean(np.asarray(window))), test_loss(n_test)))
            window = []
    return state, curve


def plot_loss_curve(curve: list, path: Path) -> Path:
    """Figure 5.34: the high-level policy's train and test loss over its updates."""
    from matplotlib.figure import Figure

    from gcpi.analysis.maps import save_figure

    fig = Figure(figsize=(5, 3.2), layout="constrained")
    ax = fig.add_subplot()
    steps, train, test = (np.array(c) for c in zip(*curve, strict=True))
    ax.plot(steps, train, label="train")
    if np.isfinite(test).any():
        ax.plot(steps, test, label="test")
    ax.set_xlabel("update")
    ax.set_ylabel("MSE (eq. 5.6)")
    ax.set_yscale("log")
    ax.legend()
    return save_figure(fig, path)


def make_guide(config: GoalSections, inputs: Inputs, eval_goals: np.ndarray, ctx: RunContext,
               saved: dict[str, Any] | None) -> TrajectoryGuide | PolicyGuide | None:
    """The guide the ``subgoals`` section asks for (the high-level policy restored from ``saved`` or pre-trained)."""
    method = config.subgoals.method
    if method == "none":
        return None
    if method == "trajectory":
        guide = TrajectoryGuide(inputs.dataset, inputs.rows, inputs.encoder, config.subgoals.every)
        guide.precompute(eval_goals)
        return guide
    if saved is not None and "high_level" in saved:
        return PolicyGuide(high_level.from_state_dict(saved["high_level"], config.high_level))
    state, curve = pretrain_high_level(inputs.dataset, inputs.rows, inputs.encoder, config.high_level,
                                       config.subgoals.every, config.env.agent, config.goal.goals_at_rest, ctx.seed)
    guide = PolicyGuide(state)
    # The curve goes to artifacts: metrics are logged against env steps, and pre-training precedes step 0.
    _, train, test = curve[-1]
    ctx.report({"high_level/train_loss": train, "high_level/test_loss": test}, 0)
    with tempfile.TemporaryDirectory(prefix="gcpi-high-level-") as tmp:  # the workdir is every run's
        ctx.log_artifact(plot_loss_curve(curve, Path(tmp) / "loss.png"), "high_level")
        table = Path(tmp) / "loss.csv"
        table.write_text("update,train_loss,test_loss\n" + "".join(f"{u},{a:.6g},{b:.6g}\n" for u, a, b in curve))
        ctx.log_artifact(table, "high_level")
    ctx.save_checkpoint(guide.state_dict(), 0)  # last: a restart does not pre-train again, and lost nothing
    return guide


__all__ = ["PolicyGuide", "TrajectoryGuide", "followable_rows", "guided", "make_guide", "rollout", "training_view"]
