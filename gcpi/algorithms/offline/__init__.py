"""Offline goal-conditioned learners of the offline phase (thesis 5.3.1): pure JAX, no I/O.

* ``iql``: Implicit Q-Learning (Kostrikov et al. 2021): an expectile V, Q regressed to r + gamma V(s'),
  the policy extracted by advantage-weighted regression; no action outside the dataset is ever valued.
* ``cql``: Conservative Q-Learning (Kumar et al. 2020) on the project's TQC: its critic loss plus the
  CQL(H) penalty (a logsumexp of Q over sampled actions minus Q of the dataset's action); with the
  penalty's weight at 0 it is plain offline TQC, as the thesis ran it (figure 5.26).
* ``gcivl``: goal-conditioned implicit V-learning (OGBench, Park et al. 2024), beyond the thesis: IQL's
  expectile on a goal-conditioned V alone, with hindsight goals and a goal-reaching reward, and an AWR actor.

Each has the shape of ``gcpi.algorithms.intrinsic.rnd``: a frozen config dataclass (in
``configs``, import-light), a state pytree, ``init(key, obs_dim, act_dim, config)``, a pure jitted
``update(state, batch) -> (state, metrics)`` on a dataset batch (``obs``, ``action``, ``reward``,
``next_obs``, ``done``; a goal-conditioned observation is ``[state, goal]``) and a deterministic
``act(state, obs)`` in ``[-1, 1]``.
"""
