"""Running a pipeline on Ray Tune: a Searcher that hands Tune each stage's trial once its inputs exist.

``ChainSearcher`` holds every trial of the pipeline (``pipeline.expand_pipeline``) and suggests, in
order, the first one whose upstream trials have finished, with its input keys set to
``run:<upstream run id>/<artifact>``; chains of different seeds therefore run side by side, and a
stage waits for its own chain only. What has finished is read from the MLflow ledger (the trials'
runs, status FINISHED), not from Tune's callbacks alone, so a restored searcher (``gcpi resume``) sees
the stages that finished while the driver was down. A trial that errored for good (its retries spent)
blocks the rest of its chain; when nothing runnable is left the searcher says so, and the sweep ends.
``gcpi resume`` retries the errored trials (Tune's ``resume_errored``), which unblocks their chains.

State kept across a restore (``save``/``restore``, JSON): which trial each Tune trial id is.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from typing import Any

from ray.tune.search import Searcher

from gcpi.platform import tags as tagname
from gcpi.platform.config.pipeline import StageTrial, with_values
from gcpi.platform.ledger import tracking
from gcpi.platform.records import TrialPayload


class ChainSearcher(Searcher):
    """Suggests the trials of a pipeline in dependency order (see the module docstring)."""

    def __init__(self, payloads: list[TrialPayload], poll_s: float = 1.0) -> None:
        super().__init__()
        self._payloads = payloads  # every trial's payload (as its sweep kind builds it), by index
        self._poll_s = poll_s
        self._suggested: dict[str, int] = {}  # Tune trial id -> trial index
        self._failed: set[int] = set()  # errored for good in this driver's session
        self._ended: set[int] = set()  # returned without error in this session
        self._finished: dict[int, str] = {}  # trial index -> its MLflow run id, status FINISHED
        self._polled_at = float("-inf")

    # -- Tune's Searcher interface -------------------------------------------------------------------
    def suggest(self, trial_id: str) -> dict[str, Any] | str | None:
        if any(i not in self._finished for i in self._ended):
            self._poll(force=True)  # a trial just returned: did it finish, or end early (a stop criterion)?
        taken = set(self._suggested.values())
        pending = [p for p in self._payloads if p.index not in taken]
        blocked = self._blocked(taken)
        runnable = [p for p in pending if p.index not in blocked]
        if not runnable:
            return Searcher.FINISHED
        for fresh in (False, True):
            if fresh and not self._poll():
                break
            for payload in runnable:
                if all(i in self._finished for i in payload.upstream_trials()):
                    self._suggested[trial_id] = payload.index
                    return {"trial": self._filled(payload).to_wire()}
        return None  # waiting for an upstream stage

    def on_trial_complete(self, trial_id: str, result: Mapping[str, Any] | None = None, error: bool = False) -> None:
        index = self._suggested.get(trial_id)
        if index is None:
            return
        (self._failed if error else self._ended).add(index)

    def save(self, checkpoint_path: str) -> None:
        with open(checkpoint_path, "w") as f:
            json.dump({"format": "gcpi-chains", "suggested": self._suggested}, f)

    def restore(self, checkpoint_path: str) -> None:
        with open(checkpoint_path) as f:
            state = json.load(f)
        if not isinstance(state, dict) or state.get("format") != "gcpi-chains":
            raise ValueError(f"{checkpoint_path} is not a gcpi pipeline searcher state")
        known = {p.index for p in self._payloads}
        self._suggested = {str(k): int(v) for k, v in state["suggested"].items() if int(v) in known}
        self._failed, self._ended, self._finished = set(), set(), {}
        self._polled_at = float("-inf")

    # -- dependencies ----------------------------------------------------------------------------------
    def _blocked(self, taken: set[int]) -> set[int]:
        """Trials that cannot run in this session: errored, ended unfinished, or downstream of one."""
        dead = self._failed | {i for i in self._ended if i not in self._finished}
        blocked: set[int] = set()
        for payload in self._payloads:  # upstream trials come first: one pass settles every chain
            index = payload.index
            if index in dead or (index not in taken and any(i in blocked for i in payload.upstream_trials())):
                blocked.add(index)
        return blocked

    def _poll(self, force: bool = False) -> bool:
        """Read which trials have finished from the ledger, at most once per ``poll_s`` unless ``force``;
        False if skipped."""
        now = time.monotonic()
        if (not force and now - self._polled_at < self._poll_s) or not self._payloads:
            return False
        self._polled_at = now
        site = self._payloads[0].site
        mlflow = tracking.client(site.tracking_uri)
        query = (f"tags.`{tagname.SWEEP}` = '{site.sweep}' and tags.`{tagname.PARENT_RUN}` = '{site.parent_run_id}'"
                 " and attributes.status = 'FINISHED'")
        for run in mlflow.search_runs([site.experiment_id], query, max_results=50_000):
            index = run.data.tags.get(tagname.TRIAL_INDEX, "")
            if index.isdigit():
                self._finished[int(index)] = run.info.run_id
        return True

    def _filled(self, payload: TrialPayload) -> TrialPayload:
        """The trial's payload with its input keys set to its upstream trials' artifacts."""
        references = {key: f"run:{self._finished[source['trial']]}/{source['artifact']}"
                      for key, source in payload.inputs.items() if "trial" in source}
        return payload.with_config(with_values(payload.config, references))


def external_references(trials: list[StageTrial], mlflow: Any) -> dict[int, dict[str, str]]:
    """Per trial: its inputs named ``{run: ID}`` or ``{sweep: ...}``, as ``run:<id>/<artifact>`` references.

    Checked before anything runs: an unknown run, or a sweep without a finished trial to take, is a
    ``LookupError`` naming the input."""
    found: dict[int, dict[str, str]] = {}
    for trial in trials:
        for key, source in trial.inputs.items():
            if "external" in source:
                run_id = _external_run(source["external"], trial, mlflow, key, source["artifact"])
                found.setdefault(trial.index, {})[key] = f"run:{run_id}/{source['artifact']}"
    return found


def _external_run(spec: Mapping[str, Any], trial: StageTrial, mlflow: Any, key: str, artifact: str) -> str:
    """The run an external input names, or the one it selects among the sweep's finished trials of a phase
    that leaves ``artifact`` (a pipeline sweep holds trials of several phases)."""
    from mlflow.exceptions import MlflowException

    from gcpi.phases import PHASES

    where = f"stages.{trial.stage}.inputs.{key}"
    if "run" in spec:
        try:
            run = mlflow.get_run(spec["run"])
        except MlflowException as err:
            raise LookupError(f"{where}: no run {spec['run']!r} in the ledger ({err.message})") from None
        if run.info.status != "FINISHED":
            raise LookupError(f"{where}: run {spec['run']} has status {run.info.status}, not FINISHED")
        return spec["run"]
    experiment = mlflow.get_experiment_by_name(spec["sweep"])
    runs = [] if experiment is None else mlflow.search_runs(
        [experiment.experiment_id], f"tags.`{tagname.SWEEP}` = '{spec['sweep']}' and tags.`{tagname.KIND}` = 'trial'"
        " and attributes.status = 'FINISHED'", max_results=50_000)
    producers = {name for name, phase in PHASES.items() if artifact in phase.outputs}
    runs = [r for r in runs if r.data.tags.get(tagname.PHASE) in producers]
    if spec["select"] == "same-seed":
        runs = [r for r in runs if r.data.tags.get(tagname.SEED) == str(trial.seed)]
        if not runs:
            raise LookupError(f"{where}: sweep {spec['sweep']!r} has no finished trial of seed {trial.seed}")
        return max(runs, key=lambda r: r.info.start_time or 0).info.run_id
    scored = [r for r in runs if spec["metric"] in r.data.metrics]
    if not scored:
        raise LookupError(f"{where}: sweep {spec['sweep']!r} has no finished trial with metric {spec['metric']!r}")
    sign = 1.0 if spec["mode"] == "max" else -1.0
    return max(scored, key=lambda r: sign * r.data.metrics[spec["metric"]]).info.run_id
