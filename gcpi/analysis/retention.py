"""The information-retention probe of thesis 5.2.3: how much of the state a representation keeps.

A decoder ``f_psi`` (an MLP, 3x256 ReLU by default, as in the thesis) is trained to map a representation
``z_s`` back to its state ``s`` with the loss of eq. 5.1, ``L = ||s - f_psi(z_s)||^2`` (here averaged
over the batch and the state's dimensions: the MSE). Reported, on a train and a held-out test split,
per evaluation: the MSE over all dimensions, and the mean absolute error of x and of y (figure 5.23),
all in the state's own units.

* Conditioning, not a change of objective: the decoder sees ``z`` standardised with the train split's
  mean and std, and predicts ``s = mean_s + std_s * net(z_hat)``, so the loss is eq. 5.1 in raw units
  while the network works at unit scale (constant dimensions get std 1).
* The thesis trains 200 epochs "on the complete dataset" and shows training curves; the issue asks for
  a test split too: a seeded random ``test_fraction`` of the states, or of whole episodes when
  ``groups`` (e.g. episode ids) is given (consecutive states are near copies, so a state-wise split
  flatters the test error). The thesis gives no batch size or step size: Adam 1e-3, batches of 256.
* An epoch is one ``lax.scan`` over the shuffled train split in one jit (``train_epoch``; the remainder
  short of a batch waits for the next shuffle); the host loops over epochs only, to record the curves.

Pure JAX train step (``update``), no I/O; the phase logs ``RetentionResult.final`` and the curves.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from gcpi.algorithms.networks import MLP, pinned_precision
from gcpi.analysis.configs import RetentionConfig

_EVAL_CHUNK = 65536  # states per forward pass when evaluating a split


@struct.dataclass
class RetentionState:
    """Decoder parameters, Adam state, the train split's standardisation of z and s, the step count."""

    params: dict
    opt_state: optax.OptState
    z_mean: jax.Array
    z_std: jax.Array
    s_mean: jax.Array
    s_std: jax.Array
    step: jax.Array
    config: RetentionConfig = struct.field(pytree_node=False)


@dataclasses.dataclass(frozen=True)
class RetentionResult:
    """The trained probe, its curves (``epoch`` and ``{train,test}_{mse,abs_x,abs_y}``) and last values."""

    state: RetentionState
    curves: dict[str, np.ndarray]
    final: dict[str, float]


def _net(config: RetentionConfig, s_dim: int) -> MLP:
    return MLP(config.hidden, s_dim)


def _optimiser(config: RetentionConfig) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate)


def _stats(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    std = jnp.std(x, axis=0)
    return jnp.mean(x, axis=0), jnp.where(std > 1e-8, std, 1.0)


def init(key: jax.Array, z: jax.Array, s: jax.Array, config: RetentionConfig | None = None) -> RetentionState:
    """A fresh decoder for train representations ``z`` (N, Z) and states ``s`` (N, D), standardised on them."""
    config = config or RetentionConfig()
    z, s = jnp.asarray(z, jnp.float32), jnp.asarray(s, jnp.float32)
    params = _net(config, s.shape[1]).init(key, z[:1])["params"]
    (z_mean, z_std), (s_mean, s_std) = _stats(z), _stats(s)
    return RetentionState(params, _optimiser(config).init(params), z_mean, z_std, s_mean, s_std,
                          jnp.zeros((), jnp.int32), config)


def decode(state: RetentionState, params: dict, z: jax.Array) -> jax.Array:
    """``f_psi(z)``: (B, D) states predicted from representations (B, Z)."""
    z_hat = (z - state.z_mean) / state.z_std  # (B, Z) standardised
    out = _net(state.config, state.s_mean.shape[0]).apply({"params": params}, z_hat)  # (B, D)
    return state.s_mean + state.s_std * out  # (B, D) in the state's units


def loss(state: RetentionState, params: dict, z: jax.Array, s: jax.Array) -> jax.Array:
    """Eq. 5.1 as an MSE: mean over batch and dimensions of ``(s - f_psi(z_s))^2``."""
    err = s - decode(state, params, z)  # (B, D)
    return jnp.mean(jnp.square(err))  # ()


@jax.jit
@pinned_precision
def update(state: RetentionState, z: jax.Array, s: jax.Array) -> tuple[RetentionState, dict[str, jax.Array]]:
    """One Adam step of the decoder on a batch ``z`` (B, Z), ``s`` (B, D)."""
    value, grads = jax.value_and_grad(lambda p: loss(state, p, z, s))(state.params)
    updates, opt_state = _optimiser(state.config).update(grads, state.opt_state, state.params)
    new = state.replace(params=optax.apply_updates(state.params, updates), opt_state=opt_state,
                        step=state.step + 1)
    return new, {"retention_loss": value}


@jax.jit
def train_epoch(state: RetentionState, key: jax.Array, z: jax.Array, s: jax.Array
                ) -> tuple[RetentionState, jax.Array]:
    """One pass over ``z``, ``s`` (N, .) in shuffled batches (a ``lax.scan`` of :func:`update`); mean loss."""
    batch = min(state.config.batch_size, z.shape[0])
    n = z.shape[0] // batch
    order = jax.random.permutation(key, z.shape[0])[: n * batch].reshape(n, batch)  # (n, B)

    def step(st: RetentionState, idx: jax.Array) -> tuple[RetentionState, jax.Array]:
        st, metrics = update(st, z[idx], s[idx])
        return st, metrics["retention_loss"]

    state, losses = jax.lax.scan(step, state, order)
    return state, jnp.mean(losses)


@jax.jit
@pinned_precision
def _errors(state: RetentionState, z: jax.Array, s: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Sums over a chunk: squared error over all dims, and absolute error per dim (D,)."""
    err = s - decode(state, state.params, z)  # (B, D)
    return jnp.sum(jnp.square(err)), jnp.sum(jnp.abs(err), axis=0)


def evaluate(state: RetentionState, z: np.ndarray | jax.Array, s: np.ndarray | jax.Array) -> dict[str, float]:
    """``mse`` (over states and dims) and ``abs_x``, ``abs_y`` (mean absolute error) on a split."""
    sq, ab = 0.0, 0.0
    for i in range(0, len(z), _EVAL_CHUNK):
        a, b = _errors(state, jnp.asarray(z[i:i + _EVAL_CHUNK]), jnp.asarray(s[i:i + _EVAL_CHUNK]))
        sq, ab = sq + a, ab + b
    n, d = len(z), s.shape[1]
    x, y = state.config.xy_dims
    ab = np.asarray(ab) / n
    return {"mse": float(sq) / (n * d), "abs_x": float(ab[x]), "abs_y": float(ab[y])}


def split(n: int, test_fraction: float, seed: int, groups: np.ndarray | None = None
          ) -> tuple[np.ndarray, np.ndarray]:
    """(train, test) indices of ``n`` states: a seeded random share, or whole ``groups`` (N,) held out."""
    rng = np.random.default_rng(seed)
    if groups is None:
        order = rng.permutation(n)
        n_test = min(n - 1, max(1, round(test_fraction * n)))
        return np.sort(order[n_test:]), np.sort(order[:n_test])
    groups = np.asarray(groups)
    names = rng.permutation(np.unique(groups))
    if len(names) < 2:
        raise ValueError("a split by groups needs at least two groups")
    held = names[: min(len(names) - 1, max(1, round(test_fraction * len(names))))]
    test = np.isin(groups, held)
    return np.flatnonzero(~test), np.flatnonzero(test)


def probe(
    z: np.ndarray,
    s: np.ndarray,
    config: RetentionConfig | None = None,
    seed: int = 0,
    groups: np.ndarray | None = None,
) -> RetentionResult:
    """Train the decoder on a seeded train split of ``(z, s)`` and record both splits' errors."""
    config = config or RetentionConfig()
    z, s = np.asarray(z, np.float32).reshape(len(z), -1), np.asarray(s, np.float32)
    if len(z) != len(s):
        raise ValueError(f"{len(z)} representations for {len(s)} states")
    if len(z) > config.max_states:
        keep = np.sort(np.random.default_rng(seed).choice(len(z), config.max_states, replace=False))
        z, s, groups = z[keep], s[keep], None if groups is None else np.asarray(groups)[keep]
    train, test = split(len(z), config.test_fraction, seed, groups)
    z_tr, s_tr = jnp.asarray(z[train]), jnp.asarray(s[train])
    key_init, key = jax.random.split(jax.random.PRNGKey(seed))
    state = init(key_init, z_tr, s_tr, config)
    curves: dict[str, list[float]] = {"epoch": []}
    for epoch in range(1, config.epochs + 1):
        state, _ = train_epoch(state, jax.random.fold_in(key, epoch), z_tr, s_tr)
        if epoch % config.curve_every == 0 or epoch == config.epochs:
            curves["epoch"].append(epoch)
            for name, (zz, ss) in (("train", (z_tr, s_tr)), ("test", (z[test], s[test]))):
                for metric, value in evaluate(state, zz, ss).items():
                    curves.setdefault(f"{name}_{metric}", []).append(value)
    arrays = {k: np.asarray(v) for k, v in curves.items()}
    final = {f"retention/{k}": float(v[-1]) for k, v in arrays.items() if k != "epoch"}
    return RetentionResult(state, arrays, final)


def plot_curves(curves: dict[str, np.ndarray], path: str | Path, title: str = "") -> Path:
    """The probe's curves as in thesis figures 5.22-5.23: MSE, |error| of x and of y against epochs,
    train and test, one panel each (log scale); saves a PNG and returns its path."""
    from matplotlib.figure import Figure

    from gcpi.analysis.maps import save_figure

    panels = (("mse", "MSE over all dimensions"), ("abs_x", "mean |error| of x"), ("abs_y", "mean |error| of y"))
    fig = Figure(figsize=(12, 3.4 + 0.3 * bool(title)), layout="constrained")
    for ax, (metric, label) in zip(fig.subplots(1, 3), panels, strict=True):
        for split_name, style in (("train", "-"), ("test", "--")):
            values = curves.get(f"{split_name}_{metric}")
            if values is not None and len(values):
                ax.plot(curves["epoch"], values, style, label=split_name)
        ax.set_title(label, fontsize="medium")
        ax.set_xlabel("epoch")
        ax.set_yscale("log")
        ax.legend()
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def write_curves_csv(curves: dict[str, np.ndarray], path: str | Path) -> Path:
    """The probe's curves as CSV, one row per evaluated epoch (columns as in ``RetentionResult.curves``)."""
    path = Path(path)
    names = ["epoch", *sorted(k for k in curves if k != "epoch")]
    rows = np.column_stack([np.asarray(curves[k], np.float64) for k in names])
    np.savetxt(path, rows, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    return path
