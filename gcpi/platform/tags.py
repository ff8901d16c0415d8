"""Every MLflow tag name gcpi writes or reads on a run, in one place (issue 29).

The platform names a tag only through these constants (``from gcpi.platform import tags as tagname``, then
``tagname.SWEEP``), in tag dicts and in MLflow filter strings alike (``f"tags.`{tagname.SWEEP}` = '{name}'"``),
so that one grep finds every writer and every reader of a tag (``tests/test_records.py`` checks that no other
module of ``gcpi/platform`` spells one out). Each constant's docstring says what the tag means and who writes
it. The phases never import the platform: the tags a phase asks for (``Phase.tags``) have unprefixed keys,
which :func:`phase_tag` alone turns into tag names.

This module imports nothing: the light modules (config validation, the CLI) may use it.
"""

from __future__ import annotations

PREFIX = "gcpi."
"""What every gcpi tag name starts with (MLflow's own tags start with ``mlflow.``)."""


def phase_tag(key: str) -> str:
    """The tag name of a key a phase's ``Phase.tags`` returns (``"privileged"`` -> ``gcpi.privileged``):
    the one place a tag name is built from a phase's word (``runner.run_tags`` calls it)."""
    return PREFIX + key


# -- every gcpi run (runner.run_tags, tracking.base_tags, status.process_tags) -------------------------------

KIND = "gcpi.kind"
"""What a run is: ``run`` (``gcpi run``), ``trial`` (a sweep's trial), ``sweep`` (a sweep's parent run);
written by ``runner.run_tags`` and ``sweep._start``; the ledger reads only runs that carry it."""
PHASE = "gcpi.phase"
"""The phase a run ran (a key of ``gcpi.phases.PHASES``); on a sweep's parent the phases of its trials joined by
``>`` in pipeline order. Written by ``runner.run_tags`` and ``sweep._start``."""
SEED = "gcpi.seed"
"""The run's seed, as a decimal string; written by ``runner.run_tags``."""
GIT_COMMIT = "gcpi.git_commit"
"""The commit of the gcpi checkout that made the run (``-dirty`` with local changes, or ``unknown``); written
by ``tracking.base_tags`` on every run ``tracking.start_run`` creates."""
HOST = "gcpi.host"
"""The host name of the machine the run's process runs on (set again on every resume); written by
``tracking.base_tags`` and ``status.process_tags``, read by ``status.lost``."""
PID = "gcpi.pid"
"""The id of the process the run last ran in; written by ``status.process_tags`` (with ``HOST``), read by
``status.lost``: a RUNNING run whose process on this host is gone is LOST in the ledger."""
RESTARTS = "gcpi.restarts"
"""How many times a run that crashed was reopened and continued; written by ``runner._continue``."""

# -- a sweep's trials (runner.run_trial, kinds.*.payloads) ------------------------------------------------

SWEEP = "gcpi.sweep"
"""The name of the sweep a trial belongs to, or that a sweep's parent run is; written by ``runner.run_trial``
and ``sweep._start``, read to find a sweep's runs (ledger, sweep, chains, sweep_report)."""
TRIAL_INDEX = "gcpi.trial_index"
"""A trial's index in its sweep (the Optuna trial number in a study); written by ``runner.run_trial``, with
``SWEEP`` and ``PARENT_RUN`` what finds a trial's own run again after a retry (``runner.trial_identity``)."""
TRIAL_ID = "gcpi.trial_id"
"""Ray Tune's id of the trial a run is; written by ``runner.run_trial``."""
VARIANT = "gcpi.variant"
"""The label of a trial's searched values (``expansion.variant_label``, ``default`` without any); written by
``runner.run_trial``, the ledger's ``variant``."""
STAGE = "gcpi.stage"
"""The pipeline stage a trial is (a pipeline sweep's trials only); written by ``runner.run_trial`` from the
trial payload ``kinds.PipelineSweep.payloads`` makes, the ledger's ``stage``."""
CHAIN = "gcpi.chain"
"""The chain (one path through a pipeline's stages and their variants) a pipeline trial belongs to; written
like ``STAGE``, read by ``kinds.PipelineSweep.finish`` and the sweep report."""
NODE = "gcpi.node"
"""The Ray node id of the node a trial's latest attempt runs on (with ``HOST``, that node's host name);
written by ``runner.run_trial``."""
NODES = "gcpi.nodes"
"""The node of every attempt of a trial in order, comma-separated (the last ``runner.MAX_NODES``): a trial
retried after its node died shows where it ran before and where it continued; written by ``runner.run_trial``."""
PRUNED = "gcpi.pruned"
"""``"true"`` on a trial its sweep's scheduler stopped early (MLflow status KILLED; the ledger's PRUNED);
written by ``runner.mark_pruned``, read by the ledger and by ``runner.run_trial`` (a pruned trial never runs
again)."""

# -- lineage (context.RunContext) and what a phase asks for (Phase.tags, through phase_tag) ----------------

UPSTREAM = "gcpi.upstream."
"""Prefix of the lineage tags: ``gcpi.upstream.<artifact>`` = the id of the run the artifact (``dataset``,
``encoder``, ...) came from (:func:`upstream`); written by the run context when a run opens a ``run:``
reference, read by the ledger (its ``upstream``) and the sweep report."""


def upstream(artifact: str) -> str:
    """The lineage tag name of ``artifact``'s first path component (``encoder/params`` -> ``gcpi.upstream.encoder``)."""
    return UPSTREAM + artifact.split("/")[0]


PRIVILEGED = "gcpi.privileged"
"""``"true"`` on a run that read something a GC-pi agent may not (cheated negatives, evaluation goals): a
development run, not a result. Written from a phase's ``Phase.tags`` (``phase_tag("privileged")``) and by the
run context on a run whose upstream is privileged; read by the run context."""
PRIVILEGED_VIA = "gcpi.privileged_via"
"""On a run privileged through its input: the id of the privileged upstream run; written by the run context."""
TRAINS_ON = "gcpi.trains_on"
"""What a privileged run trains on (``eval_goal``, ``eval_goals``); written from a phase's
``Phase.tags`` (``phase_tag("trains_on")``), read by nothing in the platform."""

# -- a sweep's parent run (sweep._start, kinds, search.log_best) ---------------------------------------------

RESOURCES = "gcpi.resources"
"""JSON ``{"cpu": ..., "gpu": ...}``: the largest trial's resources; written by ``sweep._start``, read by
``sweep._restore`` (what the restored Ray must have)."""
MAX_CONCURRENT = "gcpi.max_concurrent"
"""The sweep's ``max_concurrent`` (0: no limit); written by ``sweep._start``."""
PIPELINE = "gcpi.pipeline"
"""JSON list of a pipeline sweep's stages in order (only on a pipeline's parent); written by ``sweep._start``,
read by ``kinds.kind_of_parent`` and ``kinds.PipelineSweep.finish`` (the chains)."""
SEARCH = "gcpi.search"
"""``"optuna"`` on an Optuna study's parent run and on each of its trials; written by ``sweep._start``
(parent, ``kinds.StudySweep.parent_tags``) and ``runner.run_trial`` (trials, from the study's prototype
payload), read by ``kinds.kind_of_parent``."""
SEARCH_SPEC = "gcpi.search_spec"
"""JSON of an Optuna sweep's ``search`` section, on its parent; written by ``sweep._start``
(``kinds.StudySweep.parent_tags``), read by ``kinds.StudySweep`` on a resume and at the study's end."""
STUDY_TRIALS = "gcpi.study.trials"
"""How many trials the ended Optuna study had; written by ``search.log_best`` on the parent."""
BEST = "gcpi.best."
"""Prefix of the tags of an Optuna study's best trial on the parent (:func:`best`); written by
``search.log_best``."""
BEST_SCORE = "gcpi.best.score"
"""The best trial's score (its metric's value, ``repr``); written by ``search.log_best``."""
BEST_TRIAL = "gcpi.best.trial"
"""The best trial's Optuna number; written by ``search.log_best``."""
BEST_VALUES = "gcpi.best.values"
"""JSON of the best trial's searched values; written by ``search.log_best``."""
BEST_RUN_ID = "gcpi.best.run_id"
"""The MLflow run id of the best trial, where found; written by ``search.log_best``."""


def best(key: str) -> str:
    """The tag name of one searched value of the best trial (``gcpi.best.<key>``, its value JSON)."""
    return BEST + key


# -- the tracking client ---------------------------------------------------------------------------------

CREATE_TOKEN = "gcpi.create_token"
"""A fresh id on every run ``tracking.RetryingClient.create_run`` makes: how a retry finds a run whose
creation committed although its answer was lost."""

# -- MLflow's own ------------------------------------------------------------------------------------------

PARENT_RUN = "mlflow.parentRunId"
"""MLflow's tag of a child run: its parent's run id (a trial's sweep parent); written by
``tracking.start_run``, read to find a sweep's trials (``runner.trial_identity``, chains, sweep)."""
DATASET_CONTEXT = "mlflow.data.context"
"""MLflow's tag on a run's dataset *input* (not a run tag; ``mlflow.utils.mlflow_tags.MLFLOW_DATASET_CONTEXT``):
``produced`` or ``training`` (``storage.PRODUCED``, ``storage.TRAINING``); written by the run context, read by
``storage.produced_entity`` and the sweep report."""
EXPERIMENT_KIND = "mlflow.experimentKind"
"""MLflow's *experiment* tag that picks the UI's mode for an experiment: gcpi's are ``custom_model_development``
(:data:`MODEL_TRAINING`: runs, metrics and charts) rather than the GenAI mode (traces) MLflow 3 may infer;
written by ``tracking.experiment_id`` on every experiment it returns."""
MODEL_TRAINING = "custom_model_development"
"""The value of :data:`EXPERIMENT_KIND` for model training (the MLflow UI's ``CUSTOM_MODEL_DEVELOPMENT``)."""
NOTE = "mlflow.note.content"
"""MLflow's description of an experiment (or run), shown above its runs in the UI; written on a gcpi
experiment by ``tracking.experiment_id`` (a sweep: its phases, trials and file; ``runs``: what it holds)."""
SHARED_VIEW = "mlflow.sharedViewState.gcpi"
"""MLflow's *experiment* tag holding a view of its runs table that a URL opens (``viewStateShareKey=`` the part
after ``mlflow.sharedViewState.``, see :data:`VIEW_KEY`): JSON of the columns shown;
written by ``tracking.set_run_view`` (the headline metrics of the experiment's phases as columns)."""
VIEW_KEY = SHARED_VIEW.removeprefix("mlflow.sharedViewState.")
"""The ``viewStateShareKey`` of :data:`SHARED_VIEW` in the UI's URL."""
