"""Ray Tune's ``OptunaSearch`` made to hand Tune gcpi trial payloads, and the scheduler that prunes them
(imported by the sweep driver only: it imports Ray and Optuna). ``gcpi.platform.config.search`` holds what a study
is (its spec, space and end) and imports neither; see it for what an Optuna sweep does."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import optuna
from optuna.storages import RDBStorage
from ray.tune.search.optuna import OptunaSearch

from gcpi.platform.config.expansion import variant_label
from gcpi.platform.config.pipeline import with_values
from gcpi.platform.config.search import OptunaSpec, decode, distributions, encode, resolve_storage
from gcpi.platform.execution.runner import mark_pruned, trial_identity
from gcpi.platform.ledger import tracking
from gcpi.platform.records import TrialPayload
from gcpi.platform.services.context import COMPLETE_METRIC


class ReferencedStorage(RDBStorage):
    """Optuna's RDB storage that pickles as its reference (``env:VAR``, or a URL free of credentials), never as
    the URL it resolved: Tune pickles the searcher, with the study and its trials, into ``tuner.pkl`` and
    ``searcher-state-*.pkl``. An unpickled one resolves the reference again, in the process that unpickled
    it, on its first use (``gcpi resume``'s driver: the variable must be set there)."""

    def __init__(self, reference: str, engine_kwargs: dict[str, Any] | None = None) -> None:
        self._reference, self._engine_kwargs = reference, dict(engine_kwargs or {})
        super().__init__(resolve_storage(reference), engine_kwargs=dict(self._engine_kwargs))

    @property
    def reference(self) -> str:
        """What this storage is known by in pickles and messages: ``env:VAR``, or a credential-free URL."""
        return self.__dict__["_reference"]

    def __getstate__(self) -> dict[str, Any]:
        return {"_reference": self.__dict__["_reference"], "_engine_kwargs": self.__dict__["_engine_kwargs"]}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)  # not connected: the first attribute RDBStorage needs connects (__getattr__)

    def __getattr__(self, name: str) -> Any:
        """Connect on the first use of an unpickled storage (only called for attributes it does not have yet)."""
        state = self.__dict__
        if name.startswith("__") or "_reference" not in state or state.get("_connecting"):
            raise AttributeError(name)
        state["_connecting"] = True
        try:
            RDBStorage.__init__(self, resolve_storage(state["_reference"]), engine_kwargs=dict(state["_engine_kwargs"]))
        finally:
            del state["_connecting"]
        return object.__getattribute__(self, name)


def make_searcher(spec: OptunaSpec, study_name: str, storage_url: str, prototype: TrialPayload,
                  base_config: dict[str, Any]) -> GcpiOptunaSearch:
    """The Tune searcher of ``spec``: an ``OptunaSearch`` that hands Tune complete gcpi trial payloads, each
    ``prototype`` (where it logs, its seed and resources) with the trial's number, values and config.

    Its storage holds the reference (``spec.storage``: ``env:VAR``), never the URL ``storage_url`` it
    resolved to: Tune pickles the searcher (``tuner.pkl``, ``searcher-state-*.pkl``), and a restored one
    reads the variable again when it first connects (:class:`ReferencedStorage`)."""
    sampler = (optuna.samplers.GridSampler({k: [encode(v) for v in d.grid or ()] for k, d in spec.space.items()},
                                           seed=spec.seed)
               if spec.is_grid else optuna.samplers.TPESampler(seed=spec.seed))
    sqlite = {"connect_args": {"timeout": 60}} if storage_url.startswith("sqlite") else {}
    reference = spec.storage if spec.storage and spec.storage.startswith("env:") else storage_url
    return GcpiOptunaSearch(spec, prototype, base_config, space=distributions(spec), metric=spec.metric,
                            mode=spec.mode, sampler=sampler, study_name=study_name,
                            storage=ReferencedStorage(reference, engine_kwargs=sqlite))


def make_scheduler(spec: OptunaSpec) -> Any:
    """Tune's ASHA for ``spec.pruner``, or None."""
    if spec.pruner.algorithm == "none":
        return None
    from ray.tune.schedulers import ASHAScheduler

    return ASHAScheduler(time_attr="env_step", metric=spec.metric, mode=spec.mode,
                         grace_period=spec.pruner.grace_period, max_t=spec.pruner.max_t or 10**12,
                         reduction_factor=spec.pruner.reduction_factor, stop_last_trials=False)


class GcpiOptunaSearch(OptunaSearch):
    """``OptunaSearch`` whose suggestion is a gcpi trial spec (its index is the Optuna trial number); it
    skips results that do not carry the metric yet (before a trial's first evaluation) and tells Optuna
    PRUNED for a trial stopped before its phase's end (Ray's own tells COMPLETE with the last intermediate
    value); the ledger reads it PRUNED only where the study has a pruner (else a stop criterion ended it: KILLED)."""

    def __init__(self, spec: OptunaSpec, prototype: TrialPayload, base_config: dict[str, Any], **kwargs: Any) -> None:
        self._gcpi = {"spec": spec, "prototype": prototype, "base_config": base_config}
        super().__init__(**kwargs)

    def suggest(self, trial_id: str) -> dict[str, Any] | None:
        params = super().suggest(trial_id)
        if not isinstance(params, dict):
            return params
        spec, prototype = self._gcpi["spec"], self._gcpi["prototype"]
        values = decode(spec, params)
        number = self._ot_trials[trial_id].number
        config = with_values(self._gcpi["base_config"], values) | {"name": f"{prototype.site.sweep}-{number:03d}"}
        trial = dataclasses.replace(prototype, index=number, variant=variant_label(values), config=config,
                                    search_values=values)
        return {"trial": trial.to_wire()}

    def on_trial_result(self, trial_id: str, result: dict) -> None:
        value = result.get(self._gcpi["spec"].metric)
        if isinstance(value, (int, float)) and math.isfinite(value) and not self._told(trial_id):
            super().on_trial_result(trial_id, result)

    def on_trial_complete(self, trial_id: str, result: dict | None = None, error: bool = False) -> None:
        if self._told(trial_id):
            self._completed_trials.add(trial_id)
            return
        stopped = result is not None and not error and not result.get(COMPLETE_METRIC)
        if stopped and self._gcpi["spec"].pruner.algorithm != "none":
            # recorded at once: a restore from an older snapshot must not run it on (runner.run_trial). Without
            # a pruner a stop criterion ended it: sweep._finish closes it KILLED, never PRUNED
            self._mark_pruned(self._ot_trials[trial_id].number)
        super().on_trial_complete(trial_id, None if stopped else result, error)

    def _mark_pruned(self, index: int) -> None:
        site = self._gcpi["prototype"].site
        mlflow = tracking.client(site.tracking_uri)
        identity = trial_identity(site.sweep, index, site.parent_run_id)
        if (run_id := tracking.find_run(mlflow, site.experiment_id, identity)) is not None:
            mark_pruned(mlflow, run_id)

    def _told(self, trial_id: str) -> bool:
        """Whether the study already holds this trial's end: it finished after the driver's last snapshot,
        and the restored trial only reports what its run left (``runner.run_trial``)."""
        trial = self._ot_trials.get(trial_id)
        return trial is not None and self._ot_study._storage.get_trial(trial._trial_id).state.is_finished()
