"""The thesis' Gaussian mixture over dataset states (section 5.2, "GMM-scored" negatives): a density
model that scores how likely a state is to be part of the dataset.

* scikit-learn's ``GaussianMixture`` (EM, k-means initialisation), grid-searched over
  ``n_components`` x ``covariance_type`` ({100, 300, 500} x {full, spherical, diag, tied} in the
  thesis), ``max_iter`` 200, on up to 1M dataset states drawn without replacement by a seeded rng.
* Grid points are ranked by the Bayesian Information Criterion on the states they were fitted to
  (lower is better): ``BIC = -2 log L + p log N`` with ``p`` the free parameters. The thesis' best was
  500 components, full covariances (54 h on its hardware; diag was nearly as good in 17 h).
* :func:`fit_one` fits one grid point, so a sweep can make each grid point its own trial (give every
  trial of one grid the same seed: the seed picks the subsample, and BICs compare only on the same
  states); :func:`fit_grid` fits them all here and ranks them.
* Cost: sklearn's EM keeps an ``(N, K)`` float64 responsibility matrix, 4 GB at the thesis' 1M states
  and 500 components, on top of the states themselves; size a trial's memory for it.
* A fitted model is kept as plain arrays (:class:`GaussianMixtureArrays`: weights, means, covariances,
  Cholesky factors of the precisions, the covariance type), stored as ``.npz`` or JSON, never pickled,
  and rebuilt on load: :meth:`GaussianMixtureArrays.log_likelihood` scores states in numpy (the
  formula sklearn uses, written out below), :meth:`GaussianMixtureArrays.to_sklearn` rebuilds an
  equivalent ``GaussianMixture``.

The log-density of component ``k`` with precision Cholesky factor ``U_k`` (``Sigma_k^-1 = U_k U_k^T``):
``log N(x | mu_k, Sigma_k) = -(D log 2 pi + ||(x - mu_k)^T U_k||^2) / 2 + log det U_k``, and
``log p(x) = logsumexp_k(log w_k + log N(x | mu_k, Sigma_k))``. This module does I/O on neither side:
the phase saves :meth:`GaussianMixtureArrays.to_arrays` and loads with ``np.load(allow_pickle=False)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from sklearn.mixture import GaussianMixture

from gcpi.algorithms.representation.configs import COVARIANCE_TYPES, CovarianceType, GMMConfig  # noqa: F401 (re-exported)

_CHUNK = 1 << 22  # floats of the (rows, K, D) intermediate of one scoring chunk (32 MiB in float64)


# -- the stored model -------------------------------------------------------------------------------


def _precision_shapes(covariance_type: str, k: int, d: int) -> tuple[int, ...]:
    return {"full": (k, d, d), "tied": (d, d), "diag": (k, d), "spherical": (k,)}[covariance_type]


@dataclasses.dataclass(frozen=True)
class GaussianMixtureArrays:
    """A fitted mixture as plain float64 arrays: everything needed to score states, nothing pickled."""

    covariance_type: str
    weights: np.ndarray  # (K,)
    means: np.ndarray  # (K, D)
    covariances: np.ndarray  # full (K, D, D), tied (D, D), diag (K, D), spherical (K,)
    precisions_cholesky: np.ndarray  # same shape as covariances

    def __post_init__(self) -> None:
        if self.covariance_type not in COVARIANCE_TYPES:
            raise ValueError(f"unknown covariance type {self.covariance_type!r}")
        for name in ("weights", "means", "covariances", "precisions_cholesky"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if not np.all(np.isfinite(value)):
                raise ValueError(f"GMM {name} must be finite")
            object.__setattr__(self, name, value)
        k, d = self.means.shape if self.means.ndim == 2 else (-1, -1)
        shape = _precision_shapes(self.covariance_type, k, d)
        if self.weights.shape != (k,) or self.covariances.shape != shape or self.precisions_cholesky.shape != shape:
            raise ValueError(f"inconsistent GMM shapes for {self.covariance_type!r}: weights {self.weights.shape}, "
                             f"means {self.means.shape}, covariances {self.covariances.shape}, "
                             f"precisions_cholesky {self.precisions_cholesky.shape}")
        if np.any(self.weights < 0) or abs(self.weights.sum() - 1.0) > 1e-6:
            raise ValueError("GMM weights must be non-negative and sum to 1")

    @property
    def n_components(self) -> int:
        return self.means.shape[0]

    @property
    def n_features(self) -> int:
        return self.means.shape[1]

    @classmethod
    def from_sklearn(cls, model: GaussianMixture) -> GaussianMixtureArrays:
        """The arrays of a fitted ``GaussianMixture``."""
        return cls(model.covariance_type, model.weights_, model.means_, model.covariances_,
                   model.precisions_cholesky_)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Name -> array, for ``np.savez`` (``covariance_type`` as a 0-d unicode array: no pickle)."""
        return {"covariance_type": np.array(self.covariance_type), "weights": self.weights, "means": self.means,
                "covariances": self.covariances, "precisions_cholesky": self.precisions_cholesky}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, Any]) -> GaussianMixtureArrays:
        """Rebuild from ``to_arrays`` output, an ``np.load`` archive or its JSON form (nested lists)."""
        return cls(str(np.asarray(arrays["covariance_type"])), *(
            np.asarray(arrays[k], dtype=np.float64) for k in ("weights", "means", "covariances", "precisions_cholesky")))

    def to_sklearn(self) -> GaussianMixture:
        """An equivalent fitted ``GaussianMixture`` (its fitted attributes set from the arrays)."""
        model = GaussianMixture(self.n_components, covariance_type=self.covariance_type)
        model.weights_, model.means_ = self.weights.copy(), self.means.copy()
        model.covariances_, model.precisions_cholesky_ = self.covariances.copy(), self.precisions_cholesky.copy()
        u = self.precisions_cholesky
        model.precisions_ = {"full": lambda: np.einsum("kij,klj->kil", u, u), "tied": lambda: u @ u.T}.get(
            self.covariance_type, lambda: u**2)()
        model.converged_, model.n_iter_, model.lower_bound_ = True, 0, -np.inf
        model.n_features_in_ = self.n_features
        return model

    def log_likelihood(self, states: np.ndarray) -> np.ndarray:
        """``log p(s)`` of each state ``(N, D)`` under the mixture, in numpy: ``(N,)`` float64."""
        states = np.asarray(states, dtype=np.float64)
        if states.ndim != 2 or states.shape[1] != self.n_features:
            raise ValueError(f"states must be (N, {self.n_features}), got {states.shape}")
        rows = max(1, _CHUNK // (self.n_components * self.n_features))
        out = np.empty(len(states))
        for start in range(0, len(states), rows):  # chunks bound the (rows, K, D) memory; vectorised inside
            log_joint = self._log_gaussian(states[start:start + rows]) + np.log(self.weights)  # (n, K)
            top = np.max(log_joint, axis=1, keepdims=True)  # (n, 1)
            out[start:start + rows] = top[:, 0] + np.log(np.sum(np.exp(log_joint - top), axis=1))  # logsumexp
        return out

    def _log_gaussian(self, x: np.ndarray) -> np.ndarray:
        """``log N(x | mu_k, Sigma_k)`` of every state and component: ``(n, K)``."""
        d, mu, u = self.n_features, self.means, self.precisions_cholesky
        if self.covariance_type == "full":
            k = self.n_components
            xu = (x @ u.transpose(1, 0, 2).reshape(d, k * d)).reshape(len(x), k, d)  # (n, K, D): one BLAS matmul
            xu -= np.einsum("kd,kde->ke", mu, u)  # (n, K, D): (x - mu_k)^T U_k, in place
            mahalanobis = np.einsum("nkd,nkd->nk", xu, xu)  # (n, K), no temporary of squares
            log_det = np.sum(np.log(np.diagonal(u, axis1=1, axis2=2)), axis=-1)  # (K,)
        elif self.covariance_type == "tied":
            y, m = x @ u, mu @ u  # (n, D), (K, D)
            mahalanobis = np.sum(y**2, 1)[:, None] - 2 * y @ m.T + np.sum(m**2, 1)  # (n, K)
            log_det = np.sum(np.log(np.diag(u)))  # ()
        elif self.covariance_type == "diag":
            p = u**2  # (K, D): the precisions
            mahalanobis = (x**2) @ p.T - 2 * x @ (mu * p).T + np.sum(mu**2 * p, 1)  # (n, K)
            log_det = np.sum(np.log(u), axis=1)  # (K,)
        else:  # spherical
            p = u**2  # (K,)
            mahalanobis = (np.sum(x**2, 1)[:, None] - 2 * x @ mu.T + np.sum(mu**2, 1)) * p  # (n, K)
            log_det = d * np.log(u)  # (K,)
        return -0.5 * (d * math.log(2 * math.pi) + mahalanobis) + log_det


# -- fitting -----------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GMMFit:
    """One grid point's result: its parameters, BIC on the fitted states, EM convergence, the model."""

    n_components: int
    covariance_type: str
    bic: float
    converged: bool
    n_iter: int
    model: GaussianMixtureArrays


def subsample(states: np.ndarray, max_samples: int, seed: int) -> np.ndarray:
    """At most ``max_samples`` rows of ``states`` without replacement (all of them if fewer), seeded,
    in their original order; a copy in memory (float64)."""
    n = len(states)
    if n <= max_samples:
        return np.asarray(states, dtype=np.float64)
    rows = np.sort(np.random.default_rng(seed).choice(n, size=max_samples, replace=False))
    return np.asarray(states[rows], dtype=np.float64)


def fit_one(states: np.ndarray, n_components: int, covariance_type: str, seed: int,
            config: GMMConfig | None = None) -> GMMFit:
    """Fit one grid point to ``states`` (subsampled to ``config.max_samples`` by ``seed``, which also
    seeds EM's initialisation) and score its BIC on that subsample."""
    config = config or GMMConfig()
    if covariance_type not in COVARIANCE_TYPES:
        raise ValueError(f"unknown covariance type {covariance_type!r}; expected {COVARIANCE_TYPES}")
    x = subsample(states, config.max_samples, seed)
    model = GaussianMixture(n_components, covariance_type=covariance_type, max_iter=config.max_iter,
                            tol=config.tol, reg_covar=config.reg_covar, n_init=config.n_init,
                            random_state=seed).fit(x)
    return GMMFit(int(n_components), covariance_type, float(model.bic(x)), bool(model.converged_),
                  int(model.n_iter_), GaussianMixtureArrays.from_sklearn(model))


def fit_grid(states: np.ndarray, seed: int, config: GMMConfig | None = None) -> list[GMMFit]:
    """Every grid point fitted to the same subsample, ranked by BIC (best, i.e. lowest, first)."""
    config = config or GMMConfig()
    x = subsample(states, config.max_samples, seed)
    fits = [fit_one(x, k, c, seed, config) for k, c in config.grid()]
    return sorted(fits, key=lambda f: f.bic)
