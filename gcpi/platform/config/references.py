"""The references an experiment gives its phase's inputs (``Phase.inputs``: ``data.dataset``, ``goal.encoder``...),
checked before anything is created or Ray starts: a mistake is an exit-2 line at its key, not a traceback in a
FAILED run.

A reference is ``run:<run id>/<artifact path>`` (an earlier run's artifact) or a local path. Checked in two
steps: ``reference_problem`` (its syntax, and a local path's existence and kind: no ledger needed, part of
validating a config), then ``LedgerCheck`` (the run exists in the ledger, its phase leaves that kind of
artifact, and the artifact is there), which the commands that start runs apply to every run they would start.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path, PurePosixPath
from typing import Any

from gcpi.phases import PHASES
from gcpi.platform import tags as tagname

RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,255}")
"""MLflow's own run-id rule."""
_MANIFEST, _LOCATION, _CHECKPOINT = "manifest.json", "location.json", "state.msgpack"


def parse_run_reference(reference: str) -> tuple[str, str]:
    """(run id, artifact path) of ``run:<id>/<path>``; a ValueError unless the id is one and the path stays
    inside the run's artifacts (no ``..``, not absolute, no backslash)."""
    run_id, _, artifact = reference.removeprefix("run:").partition("/")
    if not RUN_ID.fullmatch(run_id):
        raise ValueError(f"reference {reference!r}: {run_id!r} is not a run id")
    parts = PurePosixPath(artifact).parts
    if not artifact or artifact.startswith("/") or ".." in parts or "\\" in artifact:
        raise ValueError(f"reference {reference!r}: expected run:<run id>/<artifact path inside the run>")
    return run_id, artifact


def reference_problem(reference: str, kind: str) -> str | None:
    """What is wrong with ``reference`` as an input of ``kind`` (``dataset``, ``encoder``, ``gmm``), if anything
    that can be told without the ledger: a ``run:`` reference's syntax, a local path's existence and kind."""
    if reference.startswith("run:"):
        try:
            parse_run_reference(reference)
        except ValueError as err:
            return str(err)
        return None
    path = Path(reference).expanduser()
    if not path.exists():
        return f"{reference!r} is neither run:<run id>/<artifact> nor an existing path"
    if not path.is_dir():
        return f"{reference!r} is a file, not a {kind} directory"
    marks = (_MANIFEST, _LOCATION) if kind == "dataset" else (_CHECKPOINT, _LOCATION)
    if not any((path / mark).is_file() for mark in marks):
        return f"{reference!r} is not a {kind} (no {' or '.join(marks)} in it)"
    return None


def input_keys(config: Any) -> list[tuple[tuple[str, str], str, str]]:
    """((section, key), artifact kind, value) of every input of ``config``'s phase that the config sets."""
    found = []
    for dotted, kind in PHASES[config.phase].inputs.items():
        section, _, key = dotted.partition(".")
        value = getattr(getattr(config, section, None), key, "")
        if isinstance(value, str) and value:
            found.append(((section, key), kind, value))
    return found


def check_references(config: Any, src: Any, searched: Sequence[str] = (), search: tuple[Any, tuple] | None = None,
                     check: Any = None) -> None:
    """Every input reference ``config`` sets is well formed and a local one exists and is of its kind (then
    passes ``check(value, kind)`` if given): a ConfigError at the key, or, for a key in ``searched``, at its
    entry of the sweep's search (``search``: its source and the path of the search there) — or not checked
    at all when no ``search`` is given (a pipeline's wired keys, an Optuna space's yet undrawn values)."""
    for (section, key), kind, value in input_keys(config):
        dotted = f"{section}.{key}"
        if dotted in searched and search is None:
            continue
        problem = reference_problem(value, kind) or (check(value, kind) if check is not None else None)
        if problem is None:
            continue
        if dotted in searched:
            search_src, where = search
            raise search_src.error((*where, dotted), problem)
        raise src.error((section, key), problem)


class LedgerCheck:
    """Checks ``run:`` references against the ledger: the run exists, its phase leaves the artifact's kind,
    and the artifact is there. Opens the tracking store on the first ``run:`` reference only (a config
    without one touches nothing), and never creates a store that does not exist."""

    def __init__(self, workdir: Any) -> None:
        self._workdir, self._client = workdir, None

    def __call__(self, config: Any, src: Any, searched: Sequence[str] = (),
                 search: tuple[Any, tuple] | None = None) -> None:
        check_references(config, src, searched, search, check=self.problem)

    def problem(self, reference: str, kind: str) -> str | None:
        """What is wrong with the ``run:`` reference ``reference`` to an artifact of ``kind``, if anything (a
        local path: nothing more than ``reference_problem`` found)."""
        if not reference.startswith("run:"):
            return None
        run_id, artifact = parse_run_reference(reference)
        mlflow = self._store()
        if mlflow is None:
            return f"no run {run_id}: there is no ledger in {self._workdir.root} yet"
        from mlflow.exceptions import MlflowException

        try:
            run = mlflow.get_run(run_id)
        except MlflowException:
            return f"no run {run_id} in the ledger"
        phase = run.data.tags.get(tagname.PHASE)
        leaves = PHASES[phase].outputs if phase in PHASES else ()
        if artifact.split("/")[0] not in leaves or artifact.split("/")[0] != kind:
            article = "an" if phase and phase[0] in "aeiou" else "a"
            leaving = ", ".join(leaves) or "no artifact"
            what = f"{article} {phase} run, which leaves {leaving}" if phase else "not a gcpi run"
            makers = " or ".join(name for name, record in PHASES.items() if kind in record.outputs) or "gcpi"
            return f"run {run_id} is {what}: expected run:<id>/{kind} of a {makers} run"
        parent = artifact.rpartition("/")[0]
        if not any(a.path == artifact for a in mlflow.list_artifacts(run_id, parent or None)):
            state = run.info.status
            return f"run {run_id} ({state}) has no artifact {artifact!r}" + (
                " yet: it has not finished" if state != "FINISHED" else "")
        return None

    def _store(self) -> Any:
        if self._client is None:
            uri = self._workdir.tracking_uri
            if uri.startswith("sqlite:") and not (self._workdir.root / "mlflow.db").exists():
                return None
            from gcpi.platform.ledger import tracking

            self._client = tracking.client(uri)
        return self._client
