"""Running one experiment, in-process (``gcpi run``) or as a Tune trial.

Both paths make the same call, the phase's ``run(config, ctx)`` with the phase's own config
dataclass (``gcpi.phases.PHASES``); they differ only in the RunContext (checkpoints local vs. in
Ray's storage, a progress bar vs. the trial table).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Mapping
from typing import Any

from gcpi.ownership import Ownership
from gcpi.phases import PHASES
from gcpi.platform import tags as tagname
from gcpi.platform.config.loading import RunConfig, flatten, from_dict
from gcpi.platform.execution import status
from gcpi.platform.ledger import tracking
from gcpi.platform.records import TrialPayload
from gcpi.platform.services import checkpoint
from gcpi.platform.services.context import COMPLETE_METRIC, RUN_ID, LocalContext, TuneContext
from gcpi.platform.services.naming import run_name
from gcpi.platform.services.workdir import Workdir, enable_compilation_cache


def run_tags(config: RunConfig, kind: str, extra: Mapping[str, Any] | None = None) -> dict[str, str]:
    """The tags every gcpi run carries (docs/architecture.md, MLflow layout and tags): its kind, phase and
    seed, its process, the phase's own (``Phase.tags``, named by ``tagname.phase_tag``), then ``extra``
    (keys: tag names, ``tagname.SWEEP`` and the like; values made strings), which wins over the phase's."""
    phase = PHASES[config.phase]
    own = phase.tags(config.phase_config()) if phase.tags is not None else {}
    named = {tagname.phase_tag(k): v for k, v in own.items()}
    return {tagname.KIND: kind, tagname.PHASE: config.phase, tagname.SEED: str(config.seed),
            **status.process_tags(),
            **{k: str(v) for k, v in {**named, **(extra or {})}.items()}}


def headline_metrics(phases: list[str]) -> list[str]:
    """The env step, then each phase's headline metrics (``Phase.headline``), each once: the UI's columns."""
    return list(dict.fromkeys(["env_step", *(c.metric for phase in phases for c in PHASES[phase].headline)]))


def mark_pruned(mlflow: Any, run_id: str) -> None:
    """Record that a scheduler stopped this trial early: tagged pruned, KILLED."""
    tracking.set_tags(mlflow, run_id, {tagname.PRUNED: "true"})
    tracking.terminate(mlflow, run_id, "KILLED")


MAX_NODES = 100  # 100 ids of 56 hex digits and their commas stay inside MLflow's 8000 characters a tag


def ray_node_id() -> str:
    """The id of the Ray node this process (a trial's worker) runs on; "" from a stand-in ``ray`` module
    without a runtime context (the unit tests that call ``run_trial`` outside Ray install one)."""
    import ray

    context = getattr(ray, "get_runtime_context", None)
    return context().get_node_id() if context is not None else ""


def node_history(earlier: str, node: str) -> str:
    """``tagname.NODES`` after one more attempt on ``node``."""
    return ",".join([n for n in earlier.split(",") if n][-(MAX_NODES - 1):] + ([node] if node else []))


def trial_identity(sweep: str, index: int, parent_run_id: str) -> dict[str, str]:
    """The tags that find a trial's own MLflow run again (after a retry or a restore): sweep, index, parent."""
    return {tagname.SWEEP: sweep, tagname.TRIAL_INDEX: str(index), tagname.PARENT_RUN: parent_run_id}


def run_local(config: RunConfig, workdir: Workdir, show_progress: bool = True, resume_run: str | None = None,
              resume_command: Callable[[str], str] | None = None) -> tuple[str, dict[str, float]]:
    """Run ``config`` in this process, logged to experiment ``runs``; returns (run_id, final metrics).

    ``resume_run`` (a run id or its unique start) continues an earlier in-process run that did not finish,
    from its last checkpoint. Stopped by SIGINT or SIGTERM (under ``status.stop_on_signals``), the run is
    closed KILLED and ``status.Stopped`` raised, its hint ``resume_command(run_id)``.
    """
    workdir.create()
    enable_compilation_cache(workdir.jax_cache)
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, tracking.RUNS_EXPERIMENT, workdir.artifact_root,
                                        "The runs of `gcpi run FILE`, one per run, each of one phase "
                                        "(`gcpi run FILE --resume ID` continues one that stopped).")
    tracking.set_run_view(mlflow, experiment, headline_metrics(list(PHASES)))
    if resume_run is None:
        run_id = tracking.start_run(mlflow, experiment, run_name(config), run_tags(config, "run"))
    else:
        run_id = resolve_run_id(mlflow, resume_run)
    try:
        with run_ownership(workdir, run_id):  # a second `--resume` of a live run is refused here
            if resume_run is not None:
                # Checked while owning the run: a run that finished just before would otherwise pass the
                # check and be reopened with no checkpoint, emptying its dataset. Nothing is touched before.
                check_resumable(mlflow, run_id, config)
                _continue(mlflow, run_id, run_tags(config, "run"))
            ctx = LocalContext(workdir, run_id, config.seed, config.name, show_progress=show_progress)
            return run_id, _run_phase(config, ctx)
    except KeyboardInterrupt as err:
        if mlflow.get_run(run_id).info.status == "RUNNING":  # stopped before its phase began
            tracking.terminate(mlflow, run_id, status.settled(reached_end=False, failed=False))
        hint = "closed KILLED" + (f"; `{resume_command(run_id)}` {_what_resume_does(workdir, run_id)}"
                                  if resume_command else "")
        raise status.Stopped(f"run {run_id}", hint) from err
    except Exception as err:  # a crash is a stop too: say, under its traceback, how to continue the run
        if resume_command is not None:
            err.add_note(f"gcpi: run {run_id} FAILED; `{resume_command(run_id)}` {_what_resume_does(workdir, run_id)}")
        raise


def _what_resume_does(workdir: Workdir, run_id: str) -> str:
    """What ``--resume`` of a stopped in-process run will do: continue from its checkpoint, or, where it saved
    none (``checkpoint_every`` 0, or stopped before the first), run its phase again from the start."""
    try:
        saved = checkpoint.exists(workdir.runs / run_id / "checkpoint")
    except checkpoint.CheckpointCorrupt:
        saved = True  # the resume names the damage
    return ("continues it from its last checkpoint" if saved else
            "runs it again from its start (it saved no checkpoint: see the phase's checkpoint_every)")


RUN_ID_PREFIX = re.compile(r"[0-9a-f]{4,31}")
"""The start of an MLflow run id (32 hex digits), as ``gcpi ledger`` prints it (8 of them)."""


def resolve_run_id(mlflow: Any, given: str) -> str:
    """The id of the run ``given`` names: a whole run id, or the unique start of one (``gcpi ledger``'s 8
    digits). A prefix that names no run, or several, is a ResumeError listing what it matched."""
    if not RUN_ID.fullmatch(given):
        raise ResumeError(f"{given!r} is not a run id")
    if not RUN_ID_PREFIX.fullmatch(given):
        return given
    experiments = [e.experiment_id for e in mlflow.search_experiments()]
    found = mlflow.search_runs(experiments, f"attributes.run_id LIKE '{given}%'", max_results=4) if experiments else []
    if not found:
        raise ResumeError(f"no run id starts with {given!r}")
    if len(found) > 1:
        shown = ", ".join(r.info.run_id for r in found[:3]) + (", ..." if len(found) > 3 else "")
        raise ResumeError(f"{given!r} starts several run ids ({shown}): give more of it")
    return found[0].info.run_id


def run_ownership(workdir: Workdir, run_id: str) -> Ownership:
    """The OS lock that makes this process the one owner of run ``run_id`` (its checkpoint, its dataset).

    It lives in ``locks/``, never deleted: a finished run removes ``runs/<id>/``, and a lock file deleted
    while held would let the next process lock a new file of the same name beside the live owner."""
    return Ownership(workdir.root / "locks" / f"run-{run_id}.lock", f"run {run_id}")


def run_trial(params: Mapping[str, Any]) -> None:
    """The Ray Tune function trainable: one trial of a sweep, resumable from Tune's last checkpoint."""
    from ray import tune

    # one "Checkpoint successfully created at: ..." line per checkpoint in the sweep's log, at INFO
    logging.getLogger("ray.train").setLevel(logging.WARNING)
    trial = TrialPayload.from_wire(params["trial"])
    site = trial.site
    workdir = Workdir.resolve(site.workdir, site.tracking_uri, site.storage)
    enable_compilation_cache(workdir.jax_cache)
    config = from_dict(trial.config, file=f"trial {trial.index} of sweep {site.sweep}")
    mlflow = tracking.client(workdir.tracking_uri)
    identity = trial_identity(site.sweep, trial.index, site.parent_run_id)
    run_id = tracking.find_run(mlflow, site.experiment_id, identity)
    node = ray_node_id()
    tags = run_tags(config, "trial", {
        tagname.SWEEP: site.sweep, tagname.TRIAL_INDEX: trial.index, tagname.VARIANT: trial.variant,
        tagname.TRIAL_ID: tune.get_context().get_trial_id(), tagname.NODE: node, tagname.NODES: node, **trial.tags})
    resumed = run_id is not None  # a retry after a crash, or a restored sweep: continue the trial's own run
    if resumed:
        # Finished, or pruned, while the driver was down (Tune's last snapshot still had it running): it is
        # never run again; it reports what its run left (a pruned one without COMPLETE_METRIC: it stays pruned).
        earlier = mlflow.get_run(run_id)
        finished = earlier.info.status == "FINISHED"
        if finished or earlier.data.tags.get(tagname.PRUNED) == "true":
            tune.report({**earlier.data.metrics, **({COMPLETE_METRIC: 1.0} if finished else {})})
            return
        tags[tagname.NODES] = node_history(earlier.data.tags.get(tagname.NODES, ""), node)
    if not resumed:
        run_id = tracking.start_run(mlflow, site.experiment_id, run_name(config, trial.variant), tags,
                                    parent_id=site.parent_run_id)
    with run_ownership(workdir, run_id):
        if resumed:
            _continue(mlflow, run_id, tags)
        ctx = TuneContext(workdir, run_id, config.seed, config.name)
        _run_phase(config, ctx)


class ResumeError(RuntimeError):
    """A ``gcpi run --resume`` that must not go ahead; nothing was touched."""


def check_resumable(mlflow: Any, run_id: str, config: RunConfig) -> None:
    """Refuse to resume ``run_id`` with ``config`` unless it is an in-process run that did not finish, of
    the same phase, with the same config: resuming a finished run would reopen (and empty) what it left,
    and a changed config would train a run whose params and ``config.yaml`` disagree."""
    if not RUN_ID.fullmatch(run_id):
        raise ResumeError(f"{run_id!r} is not a run id")
    run = mlflow.get_run(run_id)
    tags, state = run.data.tags, run.info.status
    if tags.get(tagname.KIND) != "run":
        if tagname.KIND not in tags:
            raise ResumeError(f"run {run_id} is not a gcpi run")
        hint = f"; `gcpi resume {tags[tagname.SWEEP]}` resumes its sweep" if tags.get(tagname.SWEEP) else ""
        raise ResumeError(f"run {run_id} is a {tags[tagname.KIND]}, not a `gcpi run`{hint}")
    if state == "FINISHED":
        raise ResumeError(f"run {run_id} finished: there is nothing to resume (start a new run instead)")
    if tags.get(tagname.PHASE) != config.phase:
        raise ResumeError(f"run {run_id} is of phase {tags.get(tagname.PHASE)!r}, the config of {config.phase!r}")
    logged = run.data.params  # the flattened config, as the first start logged it (values cut at 6000)
    now = {k: v[:6000] for k, v in flatten(config).items()}
    changed = sorted(k for k in logged.keys() | now.keys() if logged.get(k) != now.get(k)) if logged else []
    if changed:
        shown = ", ".join(f"{k} ({logged.get(k, '-')} -> {now.get(k, '-')})" for k in changed[:8])
        more = f" and {len(changed) - 8} more" if len(changed) > 8 else ""
        raise ResumeError(f"run {run_id} was started with another config: {shown}{more}")


def _continue(mlflow: Any, run_id: str, tags: Mapping[str, str]) -> None:
    """Reopen a run that crashed: RUNNING again, this process' tags, one more restart counted."""
    restarts = int(mlflow.get_run(run_id).data.tags.get(tagname.RESTARTS, "0")) + 1
    tracking.reopen(mlflow, run_id)
    tracking.set_tags(mlflow, run_id, {**tags, tagname.RESTARTS: str(restarts)})


def _run_phase(config: RunConfig, ctx: LocalContext | TuneContext) -> dict[str, float]:
    """Log the config, run the phase, and close the MLflow run with the right status."""
    try:
        ctx.log_config(config)  # inside: a full disk here closes the run FAILED too
        metrics = dict(PHASES[config.phase].run(config.phase_config(), ctx))
    except BaseException as err:
        ctx.finish(status.settled(reached_end=False, failed=not status.is_stop(err)))
        raise
    ctx.finish(status.settled(reached_end=True, failed=False))
    return metrics
