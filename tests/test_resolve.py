"""``ctx.resolve``: a run reference is checked before anything is created on disk (issue 12, section 4)."""

from __future__ import annotations

import pytest
from mlflow.exceptions import MlflowException

from gcpi.platform import tracking
from gcpi.platform.context import LocalContext
from gcpi.platform.workdir import Workdir


@pytest.fixture
def ctx(tmp_path):
    workdir = Workdir.resolve(tmp_path / "w").create()
    mlflow = tracking.client(workdir.tracking_uri)
    experiment = tracking.experiment_id(mlflow, tracking.RUNS_EXPERIMENT, workdir.artifact_root)
    run_id = tracking.start_run(mlflow, experiment, "producer", {"gcpi.kind": "run"})
    (tmp_path / "manifest.json").write_text("{}")
    mlflow.log_artifact(run_id, str(tmp_path / "manifest.json"), "dataset")
    return LocalContext(workdir, run_id, 0, "consumer", show_progress=False), workdir


@pytest.mark.parametrize("reference", [
    "run:../dataset", "run:..", "run:/etc/dataset", "run:", "run:a b/dataset",  # not run ids
    "run:{id}/../../outside", "run:{id}/", "run:{id}//etc/passwd", "run:{id}/a\\..\\b",  # paths leaving the run
])
def test_a_bad_run_reference_is_refused_before_anything_is_created(ctx, reference):
    context, workdir = ctx
    with pytest.raises(ValueError, match="reference"):
        context.resolve(reference.format(id=context.run_id))
    assert not (workdir.root / "resolved").exists()


def test_an_unknown_run_is_refused_before_anything_is_created_and_a_good_one_resolves(ctx):
    context, workdir = ctx
    with pytest.raises(MlflowException):
        context.resolve("run:0123456789abcdef0123456789abcdef/dataset")
    assert not (workdir.root / "resolved").exists()
    path = context.resolve(f"run:{context.run_id}/dataset")
    assert (path / "manifest.json").read_text() == "{}"
    assert path.is_relative_to(workdir.root / "resolved" / context.run_id)
