"""The kinds of sweep, one class each: a grid or random search of explicit trials (:class:`GridSweep`), an
Optuna study (:class:`StudySweep`), a pipeline of chained stages (:class:`PipelineSweep`).

The sweep driver (``gcpi.platform.execution.sweep``) runs every kind the same way -- one parent run, one Tune
experiment, ``run_trial`` for each trial, statuses settled at the end -- and asks the kind for what differs:
its trials and their payloads, the Tuner that hands them out, what its parent run records, what a resume
checks first and what its end adds. A fourth kind is one more class here and one more entry in ``KINDS``.
The starting side is an instance made from the sweep's config; the resuming and finishing side are class
methods that read the parent run's tags alone (``gcpi resume NAME`` has no sweep file).

Where a sweep's resume state lives -- what ``gcpi resume NAME`` reads back, and who writes it:

1. **Tune's experiment directory**, ``<storage>/<name>`` (``Workdir.storage``): the trials Tune made, which
   ended and how, and each trial's checkpoints (``trial_checkpoints``); the pickled searcher of a study or a
   pipeline beside them. Written by Tune during ``fit``; read by ``Tuner.restore``.
2. **The parent run's tags** (MLflow): the largest trial's resources (``gcpi.resources``: what the restored
   Ray must have), and what tells the kinds apart (:func:`kind_of_parent`): the study's spec
   (``gcpi.search`` and ``gcpi.search_spec``), the pipeline's stages (``gcpi.pipeline``). Written when the
   sweep starts; read before Tune restores and at the end.
3. **The Optuna study** (studies only), in ``<workdir>/optuna.db`` or ``search.storage``, named after the
   sweep: every trial Optuna asked and what it was told. Written by the searcher; read by the restored
   searcher and the study's end (:meth:`StudySweep.finish`).
4. **The chain searcher's JSON** (pipelines only; ``ChainSearcher.save``, inside Tune's directory): which
   Tune trial is which pipeline trial. What has *finished* is read from the ledger instead (item 5).
5. **Each trial's own MLflow run**, found again by (sweep, trial index, parent run): its status and metrics. A
   trial that finished while the driver was down reports what its run holds and is never run again
   (``runner.run_trial``).
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any, ClassVar

from gcpi.platform import tags as tagname
from gcpi.platform.config import search
from gcpi.platform.config.loading import SweepConfig, TrialSpec, expand_trials, variant_label
from gcpi.platform.config.models import Resources
from gcpi.platform.config.pipeline import PipelineConfig, StageTrial, expand_pipeline, with_values
from gcpi.platform.config.search import OptunaSpec, OptunaSweepConfig
from gcpi.platform.execution.runner import trial_identity
from gcpi.platform.ledger import tracking
from gcpi.platform.records import SweepSite, TrialPayload
from gcpi.platform.services.workdir import Workdir


class SweepError(RuntimeError):
    """A sweep that cannot start or resume (no such sweep, nothing to restore, a study storage's variable unset)."""


class GridSweep:
    """A sweep of explicit trials, seeds x the grid or the random draws of its search space, handed to Tune as
    one ``grid_search`` (the base class: what the other kinds do differently, they override)."""

    NOUN: ClassVar[str] = "a sweep"
    """What the kind is called where a person reads it (the experiment's description)."""

    def __init__(self, sweep: SweepConfig) -> None:
        self.sweep = sweep
        self.trials: list[TrialSpec] | list[StageTrial] = expand_trials(sweep)

    # -- starting --------------------------------------------------------------------------------------------
    @property
    def phases(self) -> list[str]:
        """The phases of its trials, in pipeline order."""
        return [self.sweep.experiment_config.phase]

    @property
    def largest(self) -> dict[str, float]:
        """The largest CPU and GPU counts of any trial (what the local Ray must have, what a restore assumes)."""
        return _resources(self.sweep.resources)

    @property
    def trial_count(self) -> int:
        return len(self.trials)

    def check(self, mlflow: Any, workdir: Workdir) -> None:
        """Refuse before anything is made (a parent run, a Ray): nothing to check for a grid."""

    def parent_tags(self) -> dict[str, str]:
        """What the parent run records of the kind (what :func:`kind_of_parent` and the kind's end read)."""
        return {}

    def searched(self) -> dict[str, Any]:
        """The search dimensions, as logged on the parent run."""
        return _dimensions(self.sweep.search)

    def payloads(self, site: SweepSite) -> list[TrialPayload]:
        """What each trial receives."""
        resources = _resources(self.sweep.resources)
        return [TrialPayload(site=site, index=t.index, seed=t.seed, variant=variant_label(t.variant),
                             config=t.config.model_dump(mode="json"), resources=resources) for t in self.trials]

    def tuner(self, trainable: Any, run_config: Any, site: SweepSite, workdir: Workdir, names: dict) -> Any:
        """The Tuner of the kind: here, the payloads as one grid search."""
        from ray import tune

        payloads = [p.to_wire() for p in self.payloads(site)]
        return tune.Tuner(trainable, param_space={"trial": tune.grid_search(payloads)}, run_config=run_config,
                          tune_config=tune.TuneConfig(max_concurrent_trials=self.sweep.max_concurrent or None, **names))

    # -- resuming and finishing, from the parent run's tags ---------------------------------------------------
    @classmethod
    def is_parent(cls, tags: dict[str, str]) -> bool:
        """Whether a parent run with these tags is a sweep of this kind."""
        return True

    @classmethod
    def check_restore(cls, tags: dict[str, str], workdir: Workdir) -> None:
        """Refuse a resume before Ray starts: nothing to check for a grid."""

    @classmethod
    def pruning(cls, tags: dict[str, str]) -> bool:
        """Whether a trial that returned before its phase's end was stopped by a pruning scheduler."""
        return False

    @classmethod
    def finish(cls, tags: dict[str, str], mlflow: Any, experiment: str, parent: str, name: str,
               workdir: Workdir) -> None:
        """What the kind adds at the end, once every trial's status is settled: nothing for a grid."""


class StudySweep(GridSweep):
    """An Optuna study: Tune asks Optuna for each trial's values (``optuna_search``); its end tags the best
    trial on the parent run (``gcpi.platform.config.search``)."""

    NOUN = "an Optuna study"
    sweep: OptunaSweepConfig

    def __init__(self, sweep: OptunaSweepConfig) -> None:
        self.sweep = sweep
        self.trials = []  # asked of Optuna one by one

    @property
    def trial_count(self) -> int:
        return self.sweep.search.num_samples

    def check(self, mlflow: Any, workdir: Workdir) -> None:
        """An ``env:`` storage whose variable is unset stops here, before anything is made."""
        study_storage(self.sweep.search, workdir)

    def parent_tags(self) -> dict[str, str]:
        return {tagname.SEARCH: "optuna", tagname.SEARCH_SPEC: self.sweep.search.model_dump_json()}

    def searched(self) -> dict[str, Any]:
        return self.sweep.search.model_dump(mode="json", exclude_none=True)

    def tuner(self, trainable: Any, run_config: Any, site: SweepSite, workdir: Workdir, names: dict) -> Any:
        """A Tuner asking Optuna for each trial, ASHA pruning if asked. Each trial is ``prototype`` with the
        number, values and config Optuna's suggestion gives it."""
        from ray import tune

        from gcpi.platform.execution import optuna_search

        spec, seed = self.sweep.search, self.sweep.seeds[0]
        base = self.sweep.experiment_config.model_dump(mode="json") | {"seed": seed}
        prototype = TrialPayload(site=site, index=-1, seed=seed, variant="", config={},
                                 resources=_resources(self.sweep.resources), tags={tagname.SEARCH: "optuna"})
        searcher = optuna_search.make_searcher(spec, site.sweep, study_storage(spec, workdir), prototype, base)
        tune_config = tune.TuneConfig(search_alg=searcher, scheduler=optuna_search.make_scheduler(spec),
                                      num_samples=spec.num_samples,
                                      max_concurrent_trials=self.sweep.max_concurrent or None, **names)
        return tune.Tuner(trainable, tune_config=tune_config, run_config=run_config)

    @classmethod
    def is_parent(cls, tags: dict[str, str]) -> bool:
        return tags.get(tagname.SEARCH) == "optuna"

    @classmethod
    def check_restore(cls, tags: dict[str, str], workdir: Workdir) -> None:
        study_storage(OptunaSpec.model_validate_json(tags[tagname.SEARCH_SPEC]), workdir)

    @classmethod
    def pruning(cls, tags: dict[str, str]) -> bool:
        return json.loads(tags[tagname.SEARCH_SPEC]).get("pruner", {}).get("algorithm", "none") != "none"

    @classmethod
    def finish(cls, tags: dict[str, str], mlflow: Any, experiment: str, parent: str, name: str,
               workdir: Workdir) -> None:
        """Tell FAIL to the study's trials that never reported, print its best trial, tag it on the parent run
        with its runnable config (the trial's own ``config.yaml``) and Optuna's plots."""
        spec = OptunaSpec.model_validate_json(tags[tagname.SEARCH_SPEC])
        study = search.settle_study(spec, name, study_storage(spec, workdir))
        best = search.best_summary(spec, study)
        if best is None:
            print(f"study {name}: no trial completed ({len(study.trials)} trials)", flush=True)
            return
        run_id = tracking.find_run(mlflow, experiment, trial_identity(name, best["number"], parent))
        with tempfile.TemporaryDirectory(prefix="gcpi-best-") as tmp:
            config_yaml = Path(mlflow.download_artifacts(run_id, "config.yaml", tmp)).read_text() if run_id else ""
        search.log_best(mlflow, parent, best, config_yaml, study, run_id)
        values = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in best["values"].items())
        print(f"study {name}: {best['trials']} trials ({best['complete']} complete, {best['pruned']} pruned, "
              f"{best['failed']} failed); best trial {best['number']}: {spec.metric} = {best['score']:.4g} with "
              f"{values} (run {run_id}); its config: the parent run's artifact best/best.yaml", flush=True)


class PipelineSweep(GridSweep):
    """A pipeline: each seed's chain of stages, a stage's trial handed to Tune once its upstream trial finished
    (``chains.ChainSearcher``); its end logs the chains on the parent run."""

    NOUN = "a pipeline"
    sweep: PipelineConfig
    trials: list[StageTrial]

    def __init__(self, sweep: PipelineConfig) -> None:
        self.sweep = sweep
        self.trials = expand_pipeline(sweep)
        self._external: dict[int, dict[str, str]] = {}

    @property
    def phases(self) -> list[str]:
        return list(self.sweep.pipeline)

    @property
    def largest(self) -> dict[str, float]:
        return {"cpu": max(t.resources.cpu for t in self.trials), "gpu": max(t.resources.gpu for t in self.trials)}

    def check(self, mlflow: Any, workdir: Workdir) -> None:
        """The pipeline's ``{run}`` and ``{sweep}`` inputs as references, or a ConfigError at the input's line."""
        from gcpi.platform.execution.chains import external_references

        try:
            self._external = external_references(self.trials, mlflow)
        except LookupError as err:
            where, _, message = str(err.args[0]).partition(": ")
            raise self.sweep.error(tuple(where.split(".")), message) from None

    def parent_tags(self) -> dict[str, str]:
        return {tagname.PIPELINE: json.dumps(self.phases)}

    def searched(self) -> dict[str, Any]:
        return {stage: _dimensions(s.search) for stage, s in zip(self.sweep.pipeline, self.sweep.stage_sweeps,
                                                                 strict=True) if s.search}

    def payloads(self, site: SweepSite) -> list[TrialPayload]:
        def config(trial: StageTrial) -> dict[str, Any]:
            dumped = trial.config.model_dump(mode="json")
            return with_values(dumped, self._external[trial.index]) if trial.index in self._external else dumped

        return [TrialPayload(site=site, index=t.index, seed=t.seed, variant=variant_label(t.variant), config=config(t),
                             resources=_resources(t.resources), tags={tagname.STAGE: t.stage, tagname.CHAIN: t.chain},
                             stage=t.stage, chain=t.chain, parent=t.parent, inputs=t.inputs) for t in self.trials]

    def tuner(self, trainable: Any, run_config: Any, site: SweepSite, workdir: Workdir, names: dict) -> Any:
        from ray import tune

        from gcpi.platform.execution.chains import ChainSearcher

        payloads = self.payloads(site)
        tune_config = tune.TuneConfig(search_alg=ChainSearcher(payloads), num_samples=len(payloads),
                                      max_concurrent_trials=self.sweep.max_concurrent or None, **names)
        return tune.Tuner(trainable, tune_config=tune_config, run_config=run_config)

    @classmethod
    def is_parent(cls, tags: dict[str, str]) -> bool:
        return tagname.PIPELINE in tags

    @classmethod
    def finish(cls, tags: dict[str, str], mlflow: Any, experiment: str, parent: str, name: str,
               workdir: Workdir) -> None:
        """The pipeline per chain on the parent run: ``pipeline/chains.json`` (chain -> stage -> run id and
        status) and ``pipeline/chains.txt`` (the same as a table)."""
        stages = json.loads(tags[tagname.PIPELINE])
        chains = _chains(mlflow, experiment, parent, name)
        width = max([len("chain"), *(len(c) for c in chains)])
        lines = [f"{'chain':<{width}}  " + "  ".join(f"{stage:<20}" for stage in stages)]
        for chain, by_stage in chains.items():
            cells = [f"{by_stage[s]['run_id'][:8]} {by_stage[s]['status']:<11}" if s in by_stage else f"{'-':<20}"
                     for s in stages]
            lines.append(f"{chain:<{width}}  " + "  ".join(cells))
        lines = [line.rstrip() for line in lines]
        with tempfile.TemporaryDirectory(prefix="gcpi-chains-") as tmp:
            (Path(tmp) / "chains.json").write_text(json.dumps({"stages": stages, "chains": chains}, indent=2))
            (Path(tmp) / "chains.txt").write_text("\n".join(lines) + "\n")
            mlflow.log_artifacts(parent, tmp, "pipeline")


KINDS: tuple[type[GridSweep], ...] = (StudySweep, PipelineSweep, GridSweep)
"""Every kind, the catch-all grid last: :func:`kind_of_parent` takes the first whose ``is_parent`` holds."""


def kind_of(sweep: SweepConfig | PipelineConfig) -> GridSweep:
    """The kind of a sweep about to start, with its trials expanded."""
    if isinstance(sweep, PipelineConfig):
        return PipelineSweep(sweep)
    if isinstance(sweep, OptunaSweepConfig):
        return StudySweep(sweep)
    return GridSweep(sweep)


def kind_of_parent(tags: dict[str, str]) -> type[GridSweep]:
    """The kind of the sweep whose parent run carries ``tags`` (a resume, the end of a sweep)."""
    return next(kind for kind in KINDS if kind.is_parent(tags))


def study_storage(spec: OptunaSpec, workdir: Workdir) -> str:
    """The study's storage URL, or a :class:`SweepError` naming the unset variable of an ``env:`` one."""
    try:
        return spec.storage_url(workdir.root)
    except KeyError as err:
        raise SweepError(err.args[0]) from None


def _dimensions(space: dict[str, Any]) -> dict[str, Any]:
    return {k: v.model_dump(exclude_none=True) for k, v in space.items()}


def _resources(resources: Resources) -> dict[str, float]:
    return {"cpu": resources.cpu, "gpu": resources.gpu}


def _chains(mlflow: Any, experiment: str, parent: str, name: str) -> dict[str, dict[str, dict[str, str]]]:
    """Per leaf chain, per stage: the run id, status and trial index of the sweep's trial. A downstream chain (a
    searched stage's variant, ``"s0 goal.reward=xy"``) holds its upstream stages' runs too (chain ``"s0"``'s)."""
    query = f"tags.`{tagname.SWEEP}` = '{name}' and tags.`{tagname.PARENT_RUN}` = '{parent}'"
    chains: dict[str, dict[str, dict[str, str]]] = {}
    for run in sorted(mlflow.search_runs([experiment], query, max_results=50_000),
                      key=lambda r: int(r.data.tags.get(tagname.TRIAL_INDEX, "0"))):
        tags = run.data.tags
        chains.setdefault(tags.get(tagname.CHAIN, "?"), {})[tags.get(tagname.STAGE, "?")] = {
            "run_id": run.info.run_id, "status": run.info.status, "trial_index": tags.get(tagname.TRIAL_INDEX, "")}
    for chain, by_stage in chains.items():
        for other, runs in chains.items():
            if other != chain and chain.startswith(other + " "):
                for stage, entry in runs.items():
                    by_stage.setdefault(stage, entry)
    return {c: s for c, s in chains.items() if not any(o != c and o.startswith(c + " ") for o in chains)}
