"""Offline representation learners of the represent phase (thesis 2.6, 4.2 and 5.2): pure JAX, no I/O.

* ``encoder``: the encoder ``z = f(s)`` every learner trains (3x256 ReLU, linear to ``z_dim``, optional
  tanh), with the dataset's input normalisation inside its parameters, so the goal phase rebuilds ``f``
  from the parameters alone (``encoder.encode(params, obs)``).
* ``simclr``: SimCLR, NT-Xent over positive pairs ``(s_t, s_{t+k})`` through a 1x256 projection head
  (eq. 2.12-2.14), cosine or Euclidean similarity.
* ``temporal_distance``: ``| ||z_i - z_j||^2 - |i - j| |`` over every pair of one episode's states
  (eq. 2.15), with negative states pushed to a fixed distance (thesis 5.2.2), and the host-side sampler
  of an episode's states.
* ``inverse_dynamics``: the encoder trained through a head that predicts ``a_t`` from ``(z_t, z_{t+1})``.

Each learner has the shape of ``gcpi.algorithms.intrinsic.rnd``: a frozen config dataclass, a state
pytree, ``init(key, ...)`` and a pure jitted ``update(state, batch) -> (state, metrics)``; its
``state.encoder`` is what the phase saves.
"""
