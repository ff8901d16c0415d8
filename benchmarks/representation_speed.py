"""SimCLR step speed against this machine's own limit: FLOP/s as a share of a float32 matmul's (issue 13).

What is timed, all float32, all inputs random normal and already on the device, every function jitted and
warmed up (compiled and run once) before its clock starts, ``block_until_ready`` before it stops:

* ``peak``: a ``--peak-n`` square matmul (4096 x 4096 @ 4096 x 4096, ``2 n^3`` FLOPs), one call per
  round: the measured peak the SimCLR step is held against (same process, same XLA flags);
* the SimCLR step itself, ``simclr.update`` on AntMaze-sized inputs (29-d states, encoder 3x256 -> z 32,
  head 1x256 -> 128, ``--batch`` positive pairs = 2N states, ``--similarity``): ``--rounds`` rounds of
  ``--steps`` chained updates (each takes the previous one's state, so the device never waits on Python),
  the median seconds per update of the rounds; again at ``--context-batch`` (512, the thesis' default)
  with 16x the steps per round, as a second row;
* for where the time goes, at ``--batch`` (``--no-breakdown`` skips it): the similarity product alone
  (``(2N, d) @ (d, 2N)``), one of its two backward products (``(2N, 2N) @ (2N, d)``), yardsticks over a
  ``2N x 2N`` matrix (``2 x`` into a fresh buffer and in place: memory bandwidth and the cost of fresh
  pages; a row ``logsumexp`` and a row ``argmax``: the loss's reductions), the NT-Xent loss alone
  (forward and backward on fixed projections ``u``: similarity, masks, exp, logsumexp; no accuracy, as
  in ``update``) and
  the networks alone (encoder + head forward and backward on 2N states, a plain sum as the loss).

Everything takes its turn within each of ``--rounds`` rounds (in a rotating order), so the machine's drift
(other work on it) hits all alike; medians over the rounds are printed, and the share of peak also as the
median of each round's own share.

FLOPs of a step are counted twice: analytically (dense layers ``2 M in out`` forward for the ``M = 2N``
states, ``4 M in out`` backward, no input gradient at the first layer; the similarity product
``2 M^2 d`` forward and twice that backward, one product per operand) and by XLA's cost analysis of the
compiled update (which also counts the elementwise work). XLA's figure is used where the backend gives
one, and the output says which. The share of peak is the step's FLOP/s over the ``peak`` matmul's
(target >= 50%);
samples/s are states (2N per step) and pairs (N per step) per second.

On a CPU (2 AVX-512 cores here, other work beside it: the rounds spread) expect the peak matmul near
200-220 GFLOP/s on an idle machine and the update at N = 8192 just below the 50% target (measured idle:
44% of the medians, 46% per round, 2.4 s per update, 6800 states/s): its products run at 50-80% of
peak, but the loss's passes over the ``2N x 2N`` matrix (1 GiB at N = 8192) are no matmuls and cost
about a third of the update: a row reduction (logsumexp's sum of exp) runs far below memory bandwidth
on XLA's CPU backend (compare its row with the ``2 x`` ones), and each fresh 1 GiB temporary pays its
page faults. ``simclr`` already spares one such pass (the cosine logits' bound as logsumexp's shift
instead of a row max) and the accuracy's argmax (in ``simclr.metrics`` only): 1.2x on the update;
summing the rows by a matrix-vector product instead gained nothing, and a symmetric backward
(``(G + G^T) n``, one product fewer) lost 4x to the transpose. At N = 512 the matrix fits in cache.
On a GPU (jax[cuda]) the same script runs unchanged and prints the device; the products then run at
cuBLAS float32 rates and the passes at HBM bandwidth.

    python benchmarks/representation_speed.py
    python benchmarks/representation_speed.py --similarity euclidean --batch 4096 --rounds 7 --steps 5
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # before JAX starts (shared GPU workers)

import jax
import jax.numpy as jnp

from gcpi.algorithms.networks import MLP

# importing gcpi sets its XLA CPU flags before JAX's backend starts (the first computation): the peak
# matmul and the step run under the settings the project ships with
from gcpi.algorithms.representation import encoder, simclr

OBS_DIM = 29  # AntMaze state
ENCODER = encoder.EncoderConfig()  # 3x256 -> 32
HEAD = simclr.SimCLRConfig()  # head 1x256 -> 128, temperature 0.1
GIB = 2**30


@dataclasses.dataclass
class Timed:
    """One timed thing: ``run()`` makes ``calls`` calls and blocks on the last; seconds per call per round."""

    name: str
    run: Callable[[], None]
    calls: int
    flops: float  # per call
    bytes: float = 0.0  # per call, where the memory traffic is the point
    times: list[float] = dataclasses.field(default_factory=list)

    def time_round(self) -> None:
        start = time.perf_counter()
        self.run()
        self.times.append((time.perf_counter() - start) / self.calls)

    @property
    def seconds(self) -> float:
        return statistics.median(self.times)


def _jitted(name: str, fn: Callable[..., Any], args: tuple, flops: float, nbytes: float = 0.0) -> Timed:
    """A blocking call of ``jax.jit(fn)(*args)``, compiled and run once before any clock starts."""
    fn = jax.jit(fn)
    jax.block_until_ready(fn(*args))
    return Timed(name, lambda: jax.block_until_ready(fn(*args)), 1, flops, nbytes)


def _in_place(name: str, fn: Callable[[jax.Array], jax.Array], x: jax.Array, nbytes: float) -> Timed:
    """A blocking call of ``fn`` on a copy of ``x``, its buffer donated to the output: no fresh pages."""
    fn = jax.jit(fn, donate_argnums=0)
    held = [jax.block_until_ready(fn(x * 1.0))]

    def run() -> None:
        held[0] = jax.block_until_ready(fn(held[0]))

    return Timed(name, run, 1, 0.0, nbytes)


def _xla_cost(compiled: Any) -> dict[str, float]:
    """XLA's cost analysis of a compiled function as one dict (older JAX gives a list of them)."""
    cost = compiled.cost_analysis()
    if isinstance(cost, list | tuple):
        cost = cost[0] if cost else {}
    return dict(cost or {})


def _layers() -> list[tuple[int, int]]:
    """(in, out) of every dense layer a state passes: the encoder's, then the head's."""
    enc = [OBS_DIM, *ENCODER.hidden, ENCODER.z_dim]
    head = [ENCODER.z_dim, *HEAD.projection_hidden, HEAD.projection_dim]
    return list(itertools.pairwise(enc)) + list(itertools.pairwise(head))


def analytic_flops(n: int) -> dict[str, float]:
    """The matmul FLOPs of one update at ``n`` pairs, by part (elementwise work not counted)."""
    m, d = 2 * n, HEAD.projection_dim
    layers = _layers()
    forward = sum(2 * m * i * o for i, o in layers)
    first_in, first_out = layers[0]
    backward = 2 * forward - 2 * m * first_in * first_out  # dW and dx of every layer, no dx at the input
    return {"networks forward": forward, "networks backward": backward, "similarity forward": 2 * m * m * d,
            "similarity backward": 2 * (2 * m * m * d)}


def _inputs(n: int, similarity: str, seed: int) -> tuple[simclr.SimCLRState, dict[str, jax.Array]]:
    """A fresh learner at ``n`` pairs and a random normal batch of ``n`` pairs of states, on the device."""
    k_state, k_a, k_p = jax.random.split(jax.random.PRNGKey(seed), 3)
    config = simclr.SimCLRConfig(batch_size=n, similarity=similarity)
    state = simclr.init(k_state, jnp.zeros(OBS_DIM), jnp.ones(OBS_DIM), config, ENCODER)
    batch = {"anchor": jax.random.normal(k_a, (n, OBS_DIM)), "positive": jax.random.normal(k_p, (n, OBS_DIM))}
    return state, jax.block_until_ready(batch)


class Step:
    """``simclr.update`` at ``n`` pairs: compiled, its XLA cost and memory, warmed up; ``steps`` per round."""

    def __init__(self, n: int, similarity: str, steps: int, seed: int) -> None:
        self.n = n
        self.state, self.batch = _inputs(n, similarity, seed)
        compiled = simclr.update.lower(self.state, self.batch).compile()
        self.xla = _xla_cost(compiled)
        memory = compiled.memory_analysis()
        self.temp_bytes = getattr(memory, "temp_size_in_bytes", None) if memory is not None else None
        self.analytic = analytic_flops(n)
        self.state, _ = simclr.update(self.state, self.batch)  # warm-up: the jit cache's compile and a run
        jax.block_until_ready(self.state)
        if self.xla.get("flops", 0.0) > 0.0:
            self.flops, self.source = self.xla["flops"], "XLA cost analysis"
        else:
            self.flops, self.source = float(sum(self.analytic.values())), "analytic (XLA gave none)"
        self.timed = Timed(f"update N={n}", self._run, steps, self.flops)

    def _run(self) -> None:
        state = self.state
        for _ in range(self.timed.calls):
            state, _ = simclr.update(state, self.batch)  # each takes the previous state: chained
        jax.block_until_ready(state)
        self.state = state


def _parts(n: int, similarity: str, seed: int) -> list[Timed]:
    """The step's parts at ``n`` pairs, each alone (FLOPs: their matmuls only)."""
    m, d = 2 * n, HEAD.projection_dim
    k_u, k_g, k_s = jax.random.split(jax.random.PRNGKey(seed + 1), 3)
    u = jax.random.normal(k_u, (m, d))
    g = jax.random.normal(k_g, (m, m))  # 1 GiB at N = 8192

    def loss(x: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
        return simclr.nt_xent(x[:n], x[n:], HEAD.temperature, similarity, with_accuracy=False)  # as in update

    state, _ = _inputs(n, similarity, seed)
    head = MLP(HEAD.projection_hidden, HEAD.projection_dim)
    obs = jax.random.normal(k_s, (m, OBS_DIM))

    def nets(params: tuple[dict, dict]) -> jax.Array:
        enc = state.encoder.replace(net=params[0])
        return jnp.sum(head.apply({"params": params[1]}, encoder.encode(enc, obs)))

    flops = analytic_flops(n)
    net_flops = flops["networks forward"] + flops["networks backward"]
    return [
        _jitted("similarity product (2N,d)@(d,2N)", lambda x: x @ x.T, (u,), 2 * m * m * d),
        _jitted("one backward product (2N,2N)@(2N,d)", lambda a, b: a @ b, (g, u), 2 * m * m * d),
        _jitted("2x of (2N,2N) into a fresh buffer", lambda x: 2.0 * x, (g,), 0.0, 2 * 4 * m * m),  # r+w
        _in_place("2x of (2N,2N) in place (donated buffer)", lambda x: 2.0 * x, g, 2 * 4 * m * m),
        _jitted("logsumexp of the rows of (2N,2N)", lambda x: jax.nn.logsumexp(x, axis=1), (g,), 0.0,
                4 * m * m),
        _jitted("argmax of the rows of (2N,2N)", lambda x: jnp.argmax(x, axis=1), (g,), 0.0, 4 * m * m),
        _jitted("NT-Xent alone, fwd+bwd on fixed u", jax.grad(loss, has_aux=True), (u,), 3 * 2 * m * m * d),
        _jitted("networks alone, fwd+bwd on 2N states", jax.grad(nets),
                ((state.encoder.net, state.head_params),), net_flops),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=8192, help="positive pairs N per update (2N states)")
    parser.add_argument("--context-batch", type=int, default=512, help="the second row's N (0: none)")
    parser.add_argument("--similarity", choices=["cosine", "euclidean"], default="cosine")
    parser.add_argument("--rounds", type=int, default=5, help="timed rounds; the medians are reported")
    parser.add_argument("--steps", type=int, default=2,
                        help="chained updates per round at --batch (16x that at the context batch)")
    parser.add_argument("--peak-n", type=int, default=4096, help="size of the square peak matmul")
    parser.add_argument("--no-breakdown", action="store_true", help="skip timing the step's parts alone")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind} (jax {jax.__version__}, backend "
          f"{jax.default_backend()}, {os.cpu_count()} CPUs seen)")
    print(f"SimCLR update: obs {OBS_DIM}, encoder {list(ENCODER.hidden)} -> {ENCODER.z_dim}, head "
          f"{list(HEAD.projection_hidden)} -> {HEAD.projection_dim}, {args.similarity} similarity, float32; "
          f"{args.rounds} rounds, everything timed in turn within each round (medians)")

    p = args.peak_n
    a = jax.random.normal(jax.random.PRNGKey(args.seed), (p, p))
    b = jax.random.normal(jax.random.PRNGKey(args.seed + 1), (p, p))
    peak = _jitted(f"peak matmul {p}^3", lambda x, y: x @ y, (a, b), 2 * p**3)
    steps = [Step(args.batch, args.similarity, args.steps, args.seed)]
    if args.context_batch and args.context_batch != args.batch:
        steps.append(Step(args.context_batch, args.similarity, 16 * args.steps, args.seed))
    parts = [] if args.no_breakdown else _parts(args.batch, args.similarity, args.seed)
    timed = [peak] + [s.timed for s in steps] + parts
    for r in range(args.rounds):
        for t in timed[r % len(timed):] + timed[: r % len(timed)]:  # rotating order: drift hits all alike
            t.time_round()

    peak_rate = peak.flops / peak.seconds
    per_round_peak = ", ".join(f"{peak.flops / t / 1e9:.0f}" for t in peak.times)
    print(f"\npeak: float32 matmul {p}x{p} @ {p}x{p}: {1e3 * peak.seconds:.1f} ms, "
          f"{peak_rate / 1e9:.1f} GFLOP/s (by round: {per_round_peak})")

    main_step = steps[0]
    analytic = main_step.analytic
    total = sum(analytic.values())
    print(f"\nFLOPs of one update at N = {main_step.n} (M = 2N = {2 * main_step.n} states):")
    for part, f in analytic.items():
        print(f"  {part:<22}{f / 1e9:>10.2f} GFLOP  ({100 * f / total:.1f}%)")
    print(f"  {'analytic matmuls':<22}{total / 1e9:>10.2f} GFLOP")
    xla_flops = main_step.xla.get("flops")
    if xla_flops:
        transcendentals = main_step.xla.get("transcendentals", 0.0)
        print(f"  {'XLA cost analysis':<22}{xla_flops / 1e9:>10.2f} GFLOP  "
              f"(x{xla_flops / total:.3f} the analytic; transcendentals {transcendentals / 1e9:.2f} G)")
    else:
        print(f"  {'XLA cost analysis':<22}      none")
    print(f"  used: {main_step.source}")

    print(f"\n{'N pairs':>8}{'steps':>6}{'ms/update':>11}{'GFLOP/upd':>11}{'GFLOP/s':>9}{'of peak':>9}"
          f"{'per-round':>10}{'states/s':>10}{'pairs/s':>9}")
    for s in steps:
        t = s.timed
        rate = t.flops / t.seconds
        shares = [(t.flops / st) / (peak.flops / pt) for pt, st in zip(peak.times, t.times, strict=True)]
        print(f"{s.n:>8}{t.calls:>6}{1e3 * t.seconds:>11.1f}{t.flops / 1e9:>11.2f}{rate / 1e9:>9.1f}"
              f"{100 * rate / peak_rate:>8.1f}%{100 * statistics.median(shares):>9.1f}%"
              f"{2 * s.n / t.seconds:>10.0f}{s.n / t.seconds:>9.0f}")
    print("(of peak: the update's FLOP/s over the peak matmul's, of the medians; per-round: the median of "
          "each round's share; target >= 50%)")
    for s in steps:
        m = 2 * s.n
        temp = f", XLA temporaries of the update {s.temp_bytes / GIB:.2f} GiB" if s.temp_bytes else ""
        print(f"memory at N = {s.n}: the {m}x{m} float32 similarity matrix is {4 * m * m / GIB:.3f} GiB"
              f"{temp}")

    if parts:
        step_s = main_step.timed.seconds
        print(f"\nwhere the time goes at N = {main_step.n}, each part alone (GFLOP/s of its matmuls only):")
        print(f"  {'part':<46}{'ms':>9}{'GFLOP/s':>9}{'of peak':>9}{'of update':>11}")
        for t in parts:
            rate = t.flops / t.seconds
            cols = (f"{rate / 1e9:>9.1f}{100 * rate / peak_rate:>8.1f}%" if t.flops
                    else f"{t.bytes / t.seconds / 1e9:>9.1f}{'GB/s':>9}")
            print(f"  {t.name:<46}{1e3 * t.seconds:>9.1f}{cols}{100 * t.seconds / step_s:>10.1f}%")
        fwd, bwd, fresh, _, _, _, loss, nets = (t.seconds for t in parts)
        elementwise = loss - fwd - 2 * bwd
        derived = [("loss's elementwise work (loss - 3 products)", elementwise),
                   ("rest of the update (update - loss - networks)", step_s - loss - nets)]
        for name, seconds in derived:
            print(f"  {name:<46}{1e3 * seconds:>9.1f}{'':>18}{100 * seconds / step_s:>10.1f}%")
        print("  (the last two: differences of the medians above, so they carry the noise of each; the "
              f"loss's elementwise work\n  costs as much as {elementwise / fresh:.1f} fresh-buffer 2x passes "
              f"over the {2 * main_step.n}x{2 * main_step.n} matrix)")


if __name__ == "__main__":
    main()
