"""Sweeps on Ray Tune: seeds x search space -> trials, retried from checkpoints, resumable after the driver dies.

The driver expands the sweep itself (``config.expand_trials``: the random draws are seeded and shared
by the seeds of one variant) and hands Tune the explicit list as one ``grid_search``. Each trial is
the function trainable ``runner.run_trial``; it finds or creates its own MLflow child run by
(sweep, trial index), so a retried or restored trial continues its run. A trial that raises or
whose worker is killed is retried from its last checkpoint up to ``max_failures`` times
(``FailureConfig``). After the driver dies, ``resume`` restores the Tune experiment
(``Tuner.restore``, errored and unfinished trials resumed) and finishes the sweep. At the end the
driver settles every trial's MLflow status and puts the thesis-style plot on the parent run.
"""

from __future__ import annotations

import functools
import ipaddress
import json
import logging
import os
import re
import shlex
import sys
import tempfile
from pathlib import Path
from typing import Any, NoReturn

from gcpi.ownership import Ownership
from gcpi.platform import ledger, status, tracking
from gcpi.platform import tags as tagname
from gcpi.platform.config import ConfigError, SweepConfig, TrialSpec, expand_trials, variant_label
from gcpi.platform.context import COMPLETE_METRIC, worker_environment
from gcpi.platform.models import NAME_PATTERN, Resources
from gcpi.platform.pipeline import PipelineConfig, StageTrial, expand_pipeline, with_values
from gcpi.platform.runner import mark_pruned, run_trial, trial_identity
from gcpi.platform.search import OptunaSweepConfig
from gcpi.platform.workdir import Workdir


class SweepError(RuntimeError):
    """A sweep that cannot start or resume (no such sweep, nothing to restore)."""


LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
"""What keeps a local Ray on loopback. Ray 2.x binds its gRPC servers (GCS, raylets, workers) and agents
to the node IP, which on Linux is the machine's reachable address; with clusters "disabled" (the flag
Ray sets itself on macOS and Windows) the node IP is 127.0.0.1 and every server listens there only."""


def _init_ray(address: str | None, cpus_per_trial: float) -> None:
    """Start a local Ray on loopback sized to the machine, or join ``address`` / ``RAY_ADDRESS`` (which
    keeps its own network and auth settings: docs/reference.md, "Exposure and trust"); workers get the XLA
    env and the gcpi variables that carry no secret (below): Ray keeps a job's ``runtime_env`` in its state,
    where anyone who can reach the cluster reads it. A secret a trial needs comes from its worker's own environment
    (set on the worker nodes) or a 0600 file there, never from the driver (docker/README.md, "Secrets").

    A cluster joined at a loopback address (``127.0.0.1:PORT``, ``localhost:PORT``: its nodes on this machine,
    listening on loopback only, as in ``tests/test_two_nodes.py``) gets ``LOOPBACK_ENV`` too: Ray would
    otherwise rewrite the address to the machine's routable one before dialling, where nothing listens. A
    joining driver starts no Ray server and takes the node address of the node it attaches to, so the
    flag changes nothing else there."""
    address = address or os.environ.get("RAY_ADDRESS")
    if not address or _is_loopback(address):
        _loopback_ray()
    import ray

    from gcpi.platform.workdir import url_credential

    if ray.is_initialized():
        return
    env = worker_environment(cpus_per_trial)
    # The driver's variables a trial honours, none a secret: workdir and compile-cache paths, the Ray
    # storage URI (refused with a credential: workdir.url_credential), the tracking retry deadline, the
    # XLA-defaults switch, JAX's platform. Every other variable (a password, a token) stays in the driver.
    forwarded = ("GCPI_WORKDIR", "GCPI_STORAGE", "GCPI_JAX_CACHE", "GCPI_TRACKING_RETRY_S", "GCPI_XLA_DEFAULTS",
                 "JAX_PLATFORMS")
    env.update({k: os.environ[k] for k in forwarded if k in os.environ and url_credential(os.environ[k]) is None})
    options: dict[str, Any] = {"runtime_env": {"env_vars": env}, "include_dashboard": False,
                               "configure_logging": True, "logging_level": "WARNING"}
    if address:
        ray.init(address=address, **options)
        return
    ray.init(num_cpus=os.cpu_count(), **options)
    node_ip = ray.util.get_node_ip_address()
    if not ipaddress.ip_address(node_ip).is_loopback:
        ray.shutdown()
        raise SweepError(f"the local Ray would listen on {node_ip}, not on loopback only: refusing to run "
                         "(this Ray version ignores RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0)")


def _is_loopback(address: str) -> bool:
    """Whether a Ray address (``host:port``, ``ray://host:port``) names this machine's loopback."""
    host = address.removeprefix("ray://").rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a name, or "auto"
        return False


def _loopback_ray() -> None:
    """Set ``LOOPBACK_ENV`` for the Ray processes this one starts, and for Ray in this process if it is
    already imported (it reads the flag once, at import)."""
    os.environ.update(LOOPBACK_ENV)
    constants = sys.modules.get("ray._private.ray_constants")
    if constants is not None:
        constants.ENABLE_RAY_CLUSTER = False


def _quiet_tune() -> None:
    """The classic trial table (with our metric columns), without Tune's checkpoint-frequency warnings."""
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "0")
    # A search's score comes with the phase's evaluations only; the reports between them lack it.
    os.environ.setdefault("TUNE_DISABLE_STRICT_METRIC_CHECKING", "1")
    logging.getLogger("ray.tune.tune").addFilter(_no_restore_advice)


def _no_restore_advice(record: logging.LogRecord) -> bool:
    """Drop Tune's "Resume experiment with: Tuner.restore(...)": after a stop, gcpi prints its own command."""
    return "Tuner.restore(" not in record.getMessage()


def _trainable(cpu: float, gpu: float) -> Any:
    """``run_trial`` reserving what each trial's spec asks (a pipeline's stages differ), else ``cpu``/``gpu``."""
    from ray import tune

    return tune.with_resources(run_trial, functools.partial(_trial_resources, default={"cpu": cpu, "gpu": gpu}))


def _trial_resources(config: dict[str, Any], default: dict[str, float]) -> Any:
    from ray.tune import PlacementGroupFactory

    wanted = config.get("trial", {}).get("resources") or default
    return PlacementGroupFactory([{"CPU": wanted["cpu"], "GPU": wanted["gpu"]}])


def _run_config(name: str, workdir: Workdir, max_failures: int, stop: dict[str, float]) -> Any:
    from ray import tune

    from gcpi.platform.progress import SweepProgress, duration_cell, number_cell

    columns = [("env_step", "steps", number_cell(".0f")), ("steps_per_s", "steps/s", number_cell(".0f")),
               *((c.metric, c.title, c.cell) for c in ledger.HEADLINE), ("eta_s", "eta", duration_cell)]
    reporter = SweepProgress(columns, workdir.root / "logs" / f"{name}.log")
    return tune.RunConfig(
        name=name, storage_path=workdir.storage, stop=stop or None,
        failure_config=tune.FailureConfig(max_failures=max_failures),
        checkpoint_config=tune.CheckpointConfig(num_to_keep=None),  # trials empty old ones: trial_checkpoints
        progress_reporter=reporter, verbose=1,
    )


def _parent_run(mlflow: Any, experiment: str, name: str) -> str | None:
    return tracking.find_run(mlflow, experiment, {tagname.KIND: "sweep", tagname.SWEEP: name})


def run_sweep(sweep: SweepConfig | PipelineConfig, workdir: Workdir, address: str | None = None) -> list[dict[str, Any]]:
    """Run every trial of ``sweep`` on Ray Tune; returns the sweep's ledger rows when it ends.

    The driver owns the sweep (``sweep_ownership``) from before it looks for an earlier parent run to
    the end: a second ``gcpi sweep`` or ``gcpi resume`` of the name is refused, naming this process."""
    workdir.create()
    with sweep_ownership(workdir, sweep.name):
        return _start(sweep, workdir, address)


def _start(sweep: SweepConfig | PipelineConfig, workdir: Workdir, address: str | None) -> list[dict[str, Any]]:
    from ray import tune

    _quiet_tune()
    is_pipeline, is_study = isinstance(sweep, PipelineConfig), isinstance(sweep, OptunaSweepConfig)
    trials = expand_pipeline(sweep) if is_pipeline else [] if is_study else expand_trials(sweep)
    largest = _largest([t.resources for t in trials] if is_pipeline else [sweep.resources])
    _check_cores(largest["cpu"], address)
    mlflow = tracking.client(workdir.tracking_uri)
    external = _external(sweep, trials, mlflow) if is_pipeline else {}
    if is_study:
        _study_storage(sweep.search, workdir)  # an env: storage whose variable is unset stops here, nothing made
    experiment = tracking.experiment_id(mlflow, sweep.name, workdir.artifact_root)
    earlier = _parent_run(mlflow, experiment, sweep.name)
    if earlier is not None:
        if tune.Tuner.can_restore(_tune_path(workdir, sweep.name)):
            raise SweepError(f"sweep {sweep.name!r} already exists in {workdir.tracking_uri}: "
                             f"`gcpi resume {sweep.name}` continues it, or choose another name")
        tracking.terminate(mlflow, earlier, "FAILED")  # it died before Tune started: nothing to resume
    phases = sweep.pipeline if is_pipeline else [sweep.experiment_config.phase]
    parent = tracking.start_run(mlflow, experiment, sweep.name, {
        tagname.KIND: "sweep", tagname.SWEEP: sweep.name, tagname.PHASE: ">".join(phases), **status.process_tags(),
        tagname.RESOURCES: json.dumps(largest), tagname.MAX_CONCURRENT: str(sweep.max_concurrent),
        **({tagname.PIPELINE: json.dumps(phases)} if is_pipeline else {}),
        **(_study_tags(sweep) if is_study else {}),
    })
    try:
        tuner = _tuner(sweep, trials, workdir, {"sweep": sweep.name, "experiment_id": experiment,
                                                 "parent_run_id": parent}, external, largest, address)
        results, interrupted = status.graceful_fit(tuner)
    except KeyboardInterrupt as err:
        _stopped(mlflow, experiment, parent, sweep.name, workdir, getattr(err, "signum", None))
    return _finish(results, mlflow, experiment, parent, sweep.name, workdir, interrupted)


def _tuner(sweep: SweepConfig | PipelineConfig, trials: list, workdir: Workdir, identity: dict[str, str],
           external: dict[int, dict[str, str]], largest: dict[str, float], address: str | None) -> Any:
    """The parent run's params and sweep file, the local Ray (or the cluster joined), and the Tuner of the
    sweep's kind: a grid of explicit trials, a pipeline's chain searcher, or an Optuna study."""
    from ray import tune

    is_pipeline, is_study = isinstance(sweep, PipelineConfig), isinstance(sweep, OptunaSweepConfig)
    mlflow, parent = tracking.client(workdir.tracking_uri), identity["parent_run_id"]
    count = sweep.search.num_samples if is_study else len(trials)
    tracking.log_params(mlflow, parent, {"seeds": json.dumps(sweep.seeds), "trials": str(count),
                                         "search": json.dumps(_searched(sweep))})
    mlflow.log_artifact(parent, sweep.source)
    common = {**identity, "workdir": str(workdir.root), "tracking_uri": workdir.tracking_uri,
              "storage": workdir.storage}
    payloads = [_payload(t, common, external.get(t.index, {}), sweep.resources if not is_pipeline else None)
                for t in trials]

    _init_ray(address, largest["cpu"])
    trainable = _trainable(largest["cpu"], largest["gpu"])
    names = {"trial_name_creator": _trial_name, "trial_dirname_creator": _trial_name}
    run_config = _run_config(sweep.name, workdir, sweep.max_failures, dict(sweep.stop))
    if is_study:
        return _study_tuner(sweep, workdir, trainable, names, {
            **common, "seed": sweep.seeds[0], "resources": largest, "tags": {tagname.SEARCH: "optuna"}})
    if is_pipeline:
        from gcpi.platform.chains import ChainSearcher

        tune_config = tune.TuneConfig(search_alg=ChainSearcher(payloads), num_samples=len(payloads),
                                      max_concurrent_trials=sweep.max_concurrent or None, **names)
        return tune.Tuner(trainable, tune_config=tune_config, run_config=run_config)
    return tune.Tuner(trainable, param_space={"trial": tune.grid_search(payloads)}, run_config=run_config,
                      tune_config=tune.TuneConfig(max_concurrent_trials=sweep.max_concurrent or None, **names))


def _study_tags(sweep: OptunaSweepConfig) -> dict[str, str]:
    """What the parent run of an Optuna sweep records: its spec (the end of the study reads it back)."""
    return {tagname.SEARCH: "optuna", tagname.SEARCH_SPEC: sweep.search.model_dump_json()}


def _study_tuner(sweep: OptunaSweepConfig, workdir: Workdir, trainable: Any, names: dict, template: dict) -> Any:
    """A Tuner asking Optuna for each trial (``gcpi.platform.search``), ASHA pruning if asked."""
    from ray import tune

    from gcpi.platform import search

    spec = sweep.search
    base = sweep.experiment_config.model_dump(mode="json") | {"seed": sweep.seeds[0]}
    searcher = search.make_searcher(spec, sweep.name, _study_storage(spec, workdir), template, base)
    tune_config = tune.TuneConfig(search_alg=searcher, scheduler=search.make_scheduler(spec),
                                  num_samples=spec.num_samples, max_concurrent_trials=sweep.max_concurrent or None,
                                  **names)
    return tune.Tuner(trainable, tune_config=tune_config,
                      run_config=_run_config(sweep.name, workdir, sweep.max_failures, dict(sweep.stop)))


def _study_storage(spec: Any, workdir: Workdir) -> str:
    try:
        return spec.storage_url(workdir.root)
    except KeyError as err:
        raise SweepError(err.args[0]) from None


def _largest(resources: list[Resources]) -> dict[str, float]:
    """The largest CPU and GPU counts of any trial (what the local Ray must have, what a restore assumes)."""
    return {"cpu": max(r.cpu for r in resources), "gpu": max(r.gpu for r in resources)}


def _searched(sweep: SweepConfig | PipelineConfig) -> dict[str, Any]:
    """The search dimensions, per stage for a pipeline, as logged on the parent run."""
    def dims(search: dict) -> dict:
        return {k: v.model_dump(exclude_none=True) for k, v in search.items()}
    if isinstance(sweep, OptunaSweepConfig):
        return sweep.search.model_dump(mode="json", exclude_none=True)
    if isinstance(sweep, PipelineConfig):
        return {stage: dims(s.search) for stage, s in zip(sweep.pipeline, sweep.stage_sweeps, strict=True) if s.search}
    return dims(sweep.search)


def _external(pipeline: PipelineConfig, trials: list[StageTrial], mlflow: Any) -> dict[int, dict[str, str]]:
    """The pipeline's ``{run}`` and ``{sweep}`` inputs as references, or a ConfigError at the input's line."""
    from gcpi.platform.chains import external_references

    try:
        return external_references(trials, mlflow)
    except LookupError as err:
        where, _, message = str(err.args[0]).partition(": ")
        raise pipeline.error(tuple(where.split(".")), message) from None


def _payload(trial: TrialSpec | StageTrial, common: dict[str, Any], external: dict[str, str],
             resources: Resources | None) -> dict[str, Any]:
    """What a Tune trial receives: who it is, its config, where it logs, what it reserves."""
    config = trial.config.model_dump(mode="json")
    payload = {"index": trial.index, "seed": trial.seed, "variant": variant_label(trial.variant),
               "config": with_values(config, external) if external else config, **common}
    if isinstance(trial, StageTrial):
        payload.update(stage=trial.stage, chain=trial.chain, parent=trial.parent, inputs=trial.inputs,
                       resources={"cpu": trial.resources.cpu, "gpu": trial.resources.gpu},
                       tags={tagname.STAGE: trial.stage, tagname.CHAIN: trial.chain})
    elif resources is not None:
        payload["resources"] = {"cpu": resources.cpu, "gpu": resources.gpu}
    return payload


def resume_sweep(name: str, workdir: Workdir, address: str | None = None) -> list[dict[str, Any]]:
    """Restore sweep ``name`` from Ray storage and finish it: errored and unfinished trials resume."""
    if not re.fullmatch(NAME_PATTERN, name):
        raise ConfigError("gcpi resume", None, "NAME", f"{name!r} is not a sweep name (letters, digits, _ . -, "
                                                       "starting with a letter or digit)")
    if not workdir.root.is_dir():
        raise SweepError(f"no sweep {name!r} to resume: there is no workdir {workdir.root}")
    workdir.create()  # warns of a workdir others can write to, before Tune unpickles its state from it
    with sweep_ownership(workdir, name):
        return _restore(name, workdir, address)


def _restore(name: str, workdir: Workdir, address: str | None) -> list[dict[str, Any]]:
    from ray import tune

    _quiet_tune()
    mlflow = tracking.client(workdir.tracking_uri)
    found = mlflow.get_experiment_by_name(name)
    parent = _parent_run(mlflow, found.experiment_id, name) if found is not None else None
    path = _tune_path(workdir, name)
    if parent is None or not tune.Tuner.can_restore(path):
        raise SweepError(f"no sweep {name!r} to resume in {workdir.tracking_uri} with Ray storage {path}")
    tags = mlflow.get_run(parent).data.tags
    resources = json.loads(tags[tagname.RESOURCES])
    _check_cores(resources["cpu"], address)
    if tags.get(tagname.SEARCH) == "optuna":  # an env: storage whose variable is unset here stops before Ray
        from gcpi.platform.search import OptunaSpec

        _study_storage(OptunaSpec.model_validate_json(tags[tagname.SEARCH_SPEC]), workdir)
    tracking.reopen(mlflow, parent)
    tracking.set_tags(mlflow, parent, status.process_tags())  # this driver owns it now
    _init_ray(address, resources["cpu"])
    try:
        tuner = tune.Tuner.restore(path, trainable=_trainable(resources["cpu"], resources["gpu"]),
                                   resume_unfinished=True, resume_errored=True)
        results, interrupted = status.graceful_fit(tuner)
    except KeyboardInterrupt as err:
        _stopped(mlflow, found.experiment_id, parent, name, workdir, getattr(err, "signum", None))
    return _finish(results, mlflow, found.experiment_id, parent, name, workdir, interrupted)


def _check_cores(cpu_per_trial: float, address: str | None) -> None:
    """Refuse a trial size the local Ray can never schedule (its trials would wait forever)."""
    cores = os.cpu_count() or 1
    if not (address or os.environ.get("RAY_ADDRESS")) and cpu_per_trial > cores:
        raise SweepError(f"resources.cpu is {cpu_per_trial:g} per trial, but the local Ray has {cores} "
                         "cores: no trial could ever start (lower it, or join a cluster with --address)")


def sweep_ownership(workdir: Workdir, name: str) -> Ownership:
    """The OS lock that makes this process the one driver of sweep ``name`` in ``workdir``."""
    return Ownership(workdir.root / "locks" / f"sweep-{name}.lock", f"sweep {name!r}")


def _tune_path(workdir: Workdir, name: str) -> str:
    return f"{workdir.storage.rstrip('/')}/{name}"


def _trial_name(trial: Any) -> str:
    spec = trial.config["trial"]
    stage = f"-{spec['stage']}" if spec.get("stage") else ""
    return f"{spec['sweep']}-{spec['index']:03d}{stage}-s{spec['seed']}"


def _finish(results: Any, mlflow: Any, experiment: str, parent: str, name: str, workdir: Workdir,
            interrupted: int | None = None) -> list[dict]:
    """Settle trial statuses in MLflow, end an Optuna study (its best trial on the parent run), plot the seed
    bands on the parent run, close it; returns the sweep's ledger rows.

    A trial's run that its own process left RUNNING is settled by ``status.settled``: FINISHED only if its
    last result says its phase reached its end, FAILED if it raised, else KILLED (the sweep was interrupted,
    or a stop criterion ended it). A trial a pruning scheduler stopped early is KILLED and tagged pruned,
    unless the sweep was interrupted (``interrupted``: the signal that stopped ``Tuner.fit``): then it may have
    been stopped by the interrupt instead, and the next ``_finish`` settles it. An interrupted sweep's parent
    is KILLED and ``status.Stopped`` raised, naming ``gcpi resume``."""
    failed = 0
    tags = mlflow.get_run(parent).data.tags
    spec = json.loads(tags[tagname.SEARCH_SPEC]) if tags.get(tagname.SEARCH) == "optuna" else None
    pruning = spec is not None and spec.get("pruner", {}).get("algorithm", "none") != "none"
    for result in results:
        trial = result.config["trial"]
        run_id = tracking.find_run(mlflow, experiment, trial_identity(name, trial["index"], parent))
        complete = bool((result.metrics or {}).get(COMPLETE_METRIC))
        if result.error is not None:
            failed += 1
        if run_id is None:
            continue
        if result.error is None and not complete and pruning and interrupted is None:
            mark_pruned(mlflow, run_id)
        elif mlflow.get_run(run_id).info.status == "RUNNING":  # its process was stopped or killed
            tracking.terminate(mlflow, run_id, status.settled(reached_end=complete, failed=result.error is not None))
    if interrupted is not None:
        _stopped(mlflow, experiment, parent, name, workdir, interrupted)
    if spec is not None:
        _end_study(spec, mlflow, experiment, parent, name, workdir)
    if tagname.PIPELINE in tags:
        _log_chains(mlflow, experiment, parent, name, json.loads(tags[tagname.PIPELINE]))
    plot_sweep(mlflow, workdir.tracking_uri, parent, name)
    tracking.terminate(mlflow, parent, "FAILED" if failed else "FINISHED")
    return ledger.ledger_rows(workdir.tracking_uri, sweep=name)


def _stopped(mlflow: Any, experiment: str, parent: str, name: str, workdir: Workdir,
             signum: int | None = None) -> NoReturn:
    """The sweep was stopped by a signal: its trials' runs still RUNNING and its parent run are KILLED (their
    checkpoints kept), and ``status.Stopped`` names the command that continues it."""
    from ray import tune

    _kill_orphans(mlflow, experiment, parent, name)
    tracking.terminate(mlflow, parent, status.KILLED)
    if tune.Tuner.can_restore(_tune_path(workdir, name)):
        hint = f"closed KILLED; `gcpi resume {name}{_where(workdir)}` continues it from its trials' last checkpoints"
    else:  # stopped before Tune saved anything: a new `gcpi sweep` of the name starts it again
        hint = "closed KILLED before any trial ran; `gcpi sweep` of the same file starts it again"
    raise status.Stopped(f"sweep {name}", hint, signum)


def _where(workdir: Workdir) -> str:
    """`` --workdir DIR`` where the workdir is not the default one (what a printed command must add)."""
    return "" if Workdir.resolve().root == workdir.root else f" --workdir {shlex.quote(str(workdir.root))}"


def _end_study(raw: dict[str, Any], mlflow: Any, experiment: str, parent: str, name: str, workdir: Workdir) -> None:
    """Tell FAIL to the study's trials that never reported, print its best trial, tag it on the parent run
    with its runnable config (the trial's own ``config.yaml``) and Optuna's plots."""
    from gcpi.platform import search

    spec = search.OptunaSpec.model_validate(raw)
    study = search.settle_study(spec, name, _study_storage(spec, workdir))
    _kill_orphans(mlflow, experiment, parent, name)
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
          f"{best['failed']} failed); best trial {best['number']}: {spec.metric} = {best['score']:.4g} with {values}"
          f" (run {run_id}); its config: the parent run's artifact best/best.yaml", flush=True)


def _log_chains(mlflow: Any, experiment: str, parent: str, name: str, stages: list[str]) -> None:
    """The pipeline per chain on the parent run: ``pipeline/chains.json`` (chain -> stage -> run id and
    status) and ``pipeline/chains.txt`` (the same as a table)."""
    query = f"tags.`{tagname.SWEEP}` = '{name}' and tags.`{tagname.PARENT_RUN}` = '{parent}'"
    chains: dict[str, dict[str, dict[str, str]]] = {}
    for run in sorted(mlflow.search_runs([experiment], query, max_results=50_000),
                      key=lambda r: int(r.data.tags.get(tagname.TRIAL_INDEX, "0"))):
        tags = run.data.tags
        chains.setdefault(tags.get(tagname.CHAIN, "?"), {})[tags.get(tagname.STAGE, "?")] = {
            "run_id": run.info.run_id, "status": run.info.status, "trial_index": tags.get(tagname.TRIAL_INDEX, "")}
    # a downstream chain (a searched stage's variant) holds its upstream stages' runs too
    for chain, by_stage in chains.items():
        for other, runs in chains.items():
            if other != chain and chain.startswith(other + " "):
                for stage, entry in runs.items():
                    by_stage.setdefault(stage, entry)
    leaves = {c: s for c, s in chains.items() if not any(o != c and o.startswith(c + " ") for o in chains)}
    width = max([len("chain"), *(len(c) for c in leaves)])
    lines = [f"{'chain':<{width}}  " + "  ".join(f"{stage:<20}" for stage in stages)]
    for chain, by_stage in leaves.items():
        cells = [f"{by_stage[s]['run_id'][:8]} {by_stage[s]['status']:<11}" if s in by_stage else f"{'-':<20}"
                 for s in stages]
        lines.append(f"{chain:<{width}}  " + "  ".join(cells))
    lines = [line.rstrip() for line in lines]
    with tempfile.TemporaryDirectory(prefix="gcpi-chains-") as tmp:
        (Path(tmp) / "chains.json").write_text(json.dumps({"stages": stages, "chains": leaves}, indent=2))
        (Path(tmp) / "chains.txt").write_text("\n".join(lines) + "\n")
        mlflow.log_artifacts(parent, tmp, "pipeline")


def _kill_orphans(mlflow: Any, experiment: str, parent: str, name: str) -> None:
    """Child runs still RUNNING once Tune is done (started after the driver's last snapshot, then forgotten
    by the restore) are KILLED: nothing will ever finish them."""
    query = (f"tags.`{tagname.SWEEP}` = '{name}' and tags.`{tagname.PARENT_RUN}` = '{parent}'"
             " and attributes.status = 'RUNNING'")
    for run in mlflow.search_runs([experiment], query, max_results=50_000):
        tracking.terminate(mlflow, run.info.run_id, "KILLED")


def plot_sweep(mlflow: Any, tracking_uri: str, parent: str, name: str) -> Path | None:
    """The thesis-style figure (distance to each evaluation goal vs env steps, mean +- std over seeds)."""
    from gcpi.analysis.curves import plot_goal_distances

    histories = ledger.sweep_goal_histories(tracking_uri, name)
    if not histories:
        return None
    with tempfile.TemporaryDirectory(prefix="gcpi-plot-") as tmp:
        path = plot_goal_distances(histories, Path(tmp) / "goal_distances.png", title=name)
        mlflow.log_artifact(parent, str(path), "plots")
    return path
