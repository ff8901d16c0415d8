"""Secrets stay out of what gcpi writes, logs, prints and passes on (issue 25, section 2).

* A study storage given as ``env:VAR`` is resolved only where the study is opened: the searcher Tune
  pickles (``tuner.pkl``, ``searcher-state-*.pkl``) holds the reference, and a restored one reads the
  variable again.
* The trials' ``runtime_env`` carries only the gcpi variables that hold no secret.
* Every URL the platform takes from config or the command line and then logs (the study storage, the
  tracking URI, the Ray storage) is refused when it carries a credential, and URLs in messages are redacted.
* docker/: MLflow's ``--allowed-hosts`` on the ``ray up`` head, the RayJob's NetworkPolicy narrowed to
  the job's pods and Ray's ports, and the README's table of what is reachable from where.
"""

from __future__ import annotations

import pickle
import re
from pathlib import Path

import pytest
import yaml

from gcpi.platform.config import search
from gcpi.platform.config.loading import ConfigError, load_sweep
from gcpi.platform.ledger import tracking
from gcpi.platform.records import SweepSite, TrialPayload
from gcpi.platform.services.workdir import Workdir, redacted, redacted_text, url_credential

ROOT = Path(__file__).resolve().parents[1]
MARKER = "hunter2-7f3a9c"  # the password: it must appear in no byte gcpi writes
VAR = "GCPI_TEST_OPTUNA_URL"

STUDY = """\
name: s
seeds: [0]
search:
  algorithm: optuna
  metric: geodesic_score
  mode: max
  num_samples: 3
  storage: {storage}
  space:
    simclr.temperature: {{loguniform: [0.01, 2.0]}}
experiment:
  phase: represent
  data: {{dataset: "run:0123abcd/dataset"}}
  represent: {{method: simclr}}
"""


def _sweep(tmp_path: Path, storage: str):
    path = tmp_path / "sweep.yaml"
    path.write_text(STUDY.format(storage=storage))
    return load_sweep(path)


def _secret_url(tmp_path: Path) -> str:
    """An Optuna storage URL with a password in it that SQLite accepts (and ignores): ``?password=``."""
    (tmp_path / "db").mkdir(exist_ok=True)
    return f"sqlite:///file:{tmp_path / 'db' / 'optuna.db'}?uri=true&password={MARKER}"


def _files_holding(directory: Path, needle: str) -> list[Path]:
    return [p for p in directory.rglob("*") if p.is_file() and needle.encode() in p.read_bytes()]


def _searcher(tmp_path: Path, workdir: Workdir):
    from gcpi.platform.execution import optuna_search  # imports Ray

    sweep = _sweep(tmp_path, f"env:{VAR}")
    spec = sweep.search
    site = SweepSite(sweep="s", experiment_id="0", parent_run_id="p", workdir=str(workdir.root),
                     tracking_uri=workdir.tracking_uri, storage=workdir.storage)
    prototype = TrialPayload(site=site, index=-1, seed=0, variant="", config={})
    base = sweep.experiment_config.model_dump(mode="json") | {"seed": 0}
    return spec, optuna_search.make_searcher(spec, "s", spec.storage_url(workdir.root), prototype, base)


# -- the study storage: the reference in Tune's pickles, the URL only where the study is opened -------


def test_an_env_storage_secret_is_in_no_file_tune_writes(tmp_path, monkeypatch):
    """The searcher as the sweep driver builds it, a trial asked and reported, then what Tune writes of it:
    ``tuner.pkl`` (the Tuner, at construction) and the searcher's state (``SearchGenerator.save_to_dir``,
    what the controller calls at each snapshot). None of it holds the password."""
    from ray import tune
    from ray.tune.search import SearchGenerator

    monkeypatch.setenv(VAR, _secret_url(tmp_path))
    workdir = Workdir.resolve(tmp_path / "w").create()
    spec, searcher = _searcher(tmp_path, workdir)
    assert searcher.suggest("t0")["trial"]["index"] == 0
    searcher.on_trial_result("t0", {spec.metric: 0.5, "env_step": 100, "training_iteration": 1})

    tune.Tuner(lambda config: None, tune_config=tune.TuneConfig(search_alg=searcher, num_samples=3),
               run_config=tune.RunConfig(name="s", storage_path=workdir.storage))
    experiment = Path(workdir.storage) / "s"
    SearchGenerator(searcher).save_to_dir(str(experiment), session_str="test")
    written = sorted(p.name for p in experiment.iterdir())
    assert "tuner.pkl" in written and any(n.startswith("searcher-state-") for n in written), written
    assert _files_holding(tmp_path / "w", MARKER) == []
    assert _files_holding(tmp_path / "w", f"env:{VAR}")  # what is kept instead: the reference
    assert MARKER.encode() not in pickle.dumps(searcher)


def test_a_restored_searcher_reads_the_variable_again(tmp_path, monkeypatch):
    """``gcpi resume``: the unpickled searcher connects on first use with the variable of the process that
    restores it, and continues the same study; unset, the error names the variable."""
    monkeypatch.setenv(VAR, _secret_url(tmp_path))
    workdir = Workdir.resolve(tmp_path / "w").create()
    spec, searcher = _searcher(tmp_path, workdir)
    searcher.suggest("t0")
    saved = pickle.dumps(searcher)

    monkeypatch.delenv(VAR)
    with pytest.raises(KeyError, match=f"{VAR} is not set"):
        pickle.loads(saved).suggest("t1")
    monkeypatch.setenv(VAR, _secret_url(tmp_path))
    restored = pickle.loads(saved)
    assert restored.suggest("t1")["trial"]["index"] == 1
    restored.on_trial_complete("t0", {spec.metric: 0.5, "gcpi_complete": 1.0})
    study = search.settle_study(spec, "s", spec.storage_url(workdir.root))
    assert [t.state.name for t in study.trials] == ["COMPLETE", "FAIL"]


def test_a_literal_storage_url_is_its_own_reference(tmp_path):
    """The default (the workdir's SQLite) and any credential-free URL are kept as they are."""
    workdir = Workdir.resolve(tmp_path / "w").create()
    spec = _sweep(tmp_path, "null").search
    assert spec.storage_reference(workdir.root) == spec.storage_url(workdir.root) == \
        f"sqlite:///{workdir.root / 'optuna.db'}"


# -- the trials' runtime_env: only the variables that hold no secret ------------------------------


def test_the_runtime_env_carries_only_the_allowed_gcpi_variables(monkeypatch, tmp_path):
    import ray

    from gcpi.platform.execution import sweep

    seen: dict = {}
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **kwargs: seen.update(kwargs))
    monkeypatch.setattr(sweep, "_loopback_ray", lambda: None)
    allowed = {"GCPI_WORKDIR": str(tmp_path), "GCPI_STORAGE": "s3://bucket/gcpi", "GCPI_JAX_CACHE": str(tmp_path),
               "GCPI_TRACKING_RETRY_S": "30", "GCPI_XLA_DEFAULTS": "0", "JAX_PLATFORMS": "cpu"}
    for name, value in allowed.items():
        monkeypatch.setenv(name, value)
    monkeypatch.setenv("GCPI_DB_PASSWORD", MARKER)  # a secret someone named like ours
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", MARKER)
    sweep._init_ray("10.0.0.1:6379", 2)
    env = seen["runtime_env"]["env_vars"]
    assert {k: env[k] for k in allowed} == allowed
    assert MARKER not in repr(seen)
    assert not {k for k in env if k.startswith("GCPI_")} - set(allowed)

    monkeypatch.setenv("GCPI_STORAGE", f"s3://AKIA:{MARKER}@bucket/gcpi")  # not used, and never passed on
    sweep._init_ray("10.0.0.1:6379", 2)
    assert "GCPI_STORAGE" not in seen["runtime_env"]["env_vars"] and MARKER not in repr(seen)


# -- credential-bearing URLs are refused: the study storage, the tracking URI, the Ray storage ------

CREDENTIAL_FORMS = [
    ("postgresql://me:{m}@db/optuna", "password in its user info"),
    ("mysql+pymysql://me:{m}/x@db/optuna", "password in its user info"),  # SQLAlchemy reads 'x' into the password
    ("https://{m}@mlflow.example.org", "user info (name@)"),
    *[(f"postgresql://db/optuna?sslmode=require&{key}={{m}}", f"query parameter {key!r}")
      for key in ("password", "passwd", "pwd", "token", "secret", "access_key", "api_key", "PassWord",
                  "X-Amz-Security-Token")],
]


@pytest.mark.parametrize(("url", "named"), CREDENTIAL_FORMS, ids=lambda v: v.split("{")[0][-24:] or v)
def test_a_study_storage_with_a_credential_is_refused_naming_its_form(tmp_path, url, named):
    with pytest.raises(ConfigError) as caught:
        _sweep(tmp_path, url.format(m=MARKER))
    err = caught.value
    assert err.key == "search.storage" and named in err.message and "env:VAR_NAME" in err.message
    assert MARKER not in str(err)


def test_user_info_without_a_password_is_accepted_outside_http(tmp_path):
    """A user name is no credential in a database URL (the password comes from ~/.pgpass or PGPASSWORD);
    in an http(s) URL the same place holds tokens (``https://TOKEN@host``), so it is refused there."""
    assert _sweep(tmp_path, "postgresql://optuna@db/optuna").search.storage == "postgresql://optuna@db/optuna"
    assert url_credential("postgresql://optuna@db/optuna") is None
    assert url_credential("https://alice@mlflow.example.org") is not None
    assert url_credential("sqlite:///tmp/optuna.db?timeout=60") is None


def test_an_env_reference_is_accepted_and_must_name_a_variable(tmp_path, monkeypatch):
    spec = _sweep(tmp_path, f"env:{VAR}").search
    monkeypatch.setenv(VAR, f"postgresql://me:{MARKER}@db/optuna")
    assert spec.storage == f"env:{VAR}" and spec.storage_url(tmp_path) == f"postgresql://me:{MARKER}@db/optuna"
    assert MARKER not in spec.model_dump_json()  # what the parent run's tags record
    with pytest.raises(ConfigError, match="no env:VAR_NAME reference"):
        _sweep(tmp_path, "'env:postgresql://me@db'")


@pytest.mark.parametrize(("flag", "variable", "kind"), [
    ("tracking_uri", "MLFLOW_TRACKING_URI", "--tracking-uri"),
    ("storage", "GCPI_STORAGE", "--storage"),
])
@pytest.mark.parametrize(("url", "named"), [
    ("postgresql://mlflow:{m}@db/mlflow", "password in its user info"),
    ("s3://AKIA:{m}@bucket/gcpi", "password in its user info"),
    ("https://mlflow.example.org/?token={m}", "query parameter 'token'"),
    ("s3://bucket/gcpi?access_key=AKIA&secret_key={m}", "query parameter 'access_key'"),
])
def test_a_workdir_uri_with_a_credential_is_refused_by_flag_or_variable(tmp_path, monkeypatch, flag, variable,
                                                                        kind, url, named):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("GCPI_STORAGE", raising=False)
    with pytest.raises(ConfigError) as caught:
        Workdir.resolve(tmp_path / "w", **{flag: url.format(m=MARKER)})
    assert str(caught.value).startswith(f"{kind}: ") and named in str(caught.value)
    monkeypatch.setenv(variable, url.format(m=MARKER))
    with pytest.raises(ConfigError) as caught:
        Workdir.resolve(tmp_path / "w")
    assert str(caught.value).startswith(f"${variable}: ") and named in str(caught.value)
    assert MARKER not in str(caught.value) and "\n" not in str(caught.value)


def test_the_cli_refuses_a_credential_uri_in_one_line(tmp_path, monkeypatch, capsys):
    from gcpi.platform import cli

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    code = cli.main(["ledger", "--workdir", str(tmp_path / "w"), "--tracking-uri",
                     f"postgresql://mlflow:{MARKER}@db/mlflow"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith("gcpi: --tracking-uri: ")
    assert "PGPASSWORD" in err and MARKER not in err
    monkeypatch.setenv("GCPI_STORAGE", f"s3://bucket/gcpi?token={MARKER}")
    code = cli.main(["resume", "s", "--workdir", str(tmp_path / "w")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("gcpi: $GCPI_STORAGE: ") and MARKER not in err


def test_credential_free_uris_resolve_as_before(tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://10.0.1.5:5000")
    monkeypatch.setenv("GCPI_STORAGE", "s3://bucket/gcpi")
    workdir = Workdir.resolve(tmp_path / "w")
    assert (workdir.tracking_uri, workdir.storage) == ("http://10.0.1.5:5000", "s3://bucket/gcpi")
    by_name = "postgresql://mlflow@db/mlflow"  # the password from ~/.pgpass or PGPASSWORD
    assert Workdir.resolve(tmp_path / "w", by_name).tracking_uri == by_name


# -- redaction of URLs in messages ------------------------------------------------------------------


@pytest.mark.parametrize(("url", "shown"), [
    ("postgresql://me:{m}@db:5432/mlflow", "postgresql://***@db:5432/mlflow"),
    ("mysql://me:{m}/x@db/mlflow", "mysql://***@db/mlflow"),
    ("https://{m}@mlflow.example.org/api", "https://***@mlflow.example.org/api"),
    ("https://h/x?run_id=7&token={m}&Api-Key={m}", "https://h/x?run_id=7&token=***&Api-Key=***"),
    ("sqlite:///tmp/m.db?timeout=60", "sqlite:///tmp/m.db?timeout=60"),
    ("/a/local/path", "/a/local/path"),
])
def test_redaction_hides_user_info_and_credential_query_values(url, shown):
    assert redacted(url.format(m=MARKER)) == shown


def test_urls_inside_an_error_message_are_redacted():
    text = redacted_text(f"HTTPConnectionPool(host='h', port=5000): Max retries exceeded with url: "
                         f"https://h:5000/api?token={MARKER} (caused by postgresql://u:{MARKER}@db/x)")
    assert MARKER not in text and "https://h:5000/api?token=***" in text and "postgresql://***@db/x" in text


def test_a_tracking_error_names_the_store_redacted(monkeypatch):
    """``tracking._retry``'s error at its deadline: the store and the last error's text, both redacted."""
    monkeypatch.setenv(tracking.RETRY_ENV, "0")

    def refused():
        raise ConnectionError(f"connection refused: https://h/api?token={MARKER}")

    with pytest.raises(tracking.TrackingUnavailable) as caught:
        tracking._retry(refused, f"https://h/?api_key={MARKER}", "get_run()")
    assert MARKER not in str(caught.value) and "api_key=***" in str(caught.value)


def test_a_dataset_source_is_logged_redacted():
    from gcpi.platform.services import storage

    entity = storage.dataset_entity("d", "0" * 64, f"s3://bucket/datasets/r?X-Amz-Signature={MARKER}", None, None)
    assert MARKER not in entity.source and "X-Amz-Signature=***" in entity.source


# -- docker/: MLflow's allowed hosts, the RayJob's NetworkPolicy, the README's table -----------------

RAY_UP = ROOT / "docker" / "ray-cluster.yaml"
RAYJOB = ROOT / "docker" / "kuberay" / "rayjob.yaml"
README = ROOT / "docker" / "README.md"


def _mlflow_server_command(config: dict) -> str:
    lines = [line for line in config["head_start_ray_commands"] if "mlflow server" in line]
    assert len(lines) == 1, lines
    return lines[0]


def test_the_ray_up_mlflow_server_admits_only_the_head_and_localhost_as_hosts():
    """``--allowed-hosts``: the head's address (what the trials' MLFLOW_TRACKING_URI names) and localhost (the
    ssh tunnel); no wildcard, so a DNS-rebinding name is refused."""
    command = _mlflow_server_command(yaml.safe_load(RAY_UP.read_text()))
    found = re.search(r"--allowed-hosts[= ]\"?([^\"\s]+)\"?", command)
    assert found, command
    hosts = found.group(1).split(",")
    assert "*" not in "".join(hosts), hosts
    assert {"$HEAD_IP:5000", "localhost:5000", "127.0.0.1:5000"} <= set(hosts), hosts
    # the address the trials are given is the one allowed
    assert "MLFLOW_TRACKING_URI=http://%s:5000" in command and 'HEAD_IP=$(hostname -I' in command


def _policy(docs: list[dict]) -> dict:
    [policy] = [d for d in docs if d["kind"] == "NetworkPolicy"]
    return policy


def _ray_ports(docs: list[dict]) -> set[int]:
    """The ports the job's Ray pods listen on: the pinned rayStartParams (the same in every group) and
    KubeRay's fixed ones."""
    spec = next(d for d in docs if d["kind"] == "RayJob")["spec"]["rayClusterSpec"]
    groups = [spec["headGroupSpec"], *spec["workerGroupSpecs"]]
    pinned = ("node-manager-port", "object-manager-port", "runtime-env-agent-port", "dashboard-agent-grpc-port",
              "dashboard-agent-listen-port", "metrics-export-port")
    for group in groups:
        missing = [k for k in pinned if k not in group["rayStartParams"]]
        assert not missing, f"{group.get('groupName', 'head')}: Ray would pick {missing} at random"
        assert {k: group["rayStartParams"][k] for k in pinned} == {k: groups[0]["rayStartParams"][k] for k in pinned}
    return {6379, 8265, 10001} | {int(groups[0]["rayStartParams"][k]) for k in pinned}


def test_the_rayjob_network_policy_admits_only_the_jobs_pods_on_rays_ports():
    docs = list(yaml.safe_load_all(RAYJOB.read_text()))
    policy = _policy(docs)["spec"]
    job = next(d for d in docs if d["kind"] == "RayJob")
    name = job["metadata"]["name"]
    pods = job["spec"]["rayClusterSpec"]["headGroupSpec"]["template"]["metadata"]["labels"]
    assert policy["podSelector"]["matchLabels"].items() <= pods.items() and "app.kubernetes.io/instance" in \
        policy["podSelector"]["matchLabels"]
    ray_ports = _ray_ports(docs)
    admitted: dict[str, set[int]] = {}
    for rule in policy["ingress"]:
        assert rule.get("from") and rule.get("ports"), f"a rule admits everyone or every port: {rule}"
        ports = set()
        for port in rule["ports"]:
            ports |= set(range(port["port"], port.get("endPort", port["port"]) + 1))
        for peer in rule["from"]:
            assert "ipBlock" not in peer and peer != {"podSelector": {}}, peer
            if "namespaceSelector" in peer:
                key = "operator"
            else:
                labels = peer["podSelector"]["matchLabels"]
                key = "submitter" if labels == {"batch.kubernetes.io/job-name": name} else "ray"
                if key == "ray":
                    assert labels.items() <= pods.items() and labels.get("app.kubernetes.io/instance") == name
            admitted.setdefault(key, set()).update(ports)
    assert admitted.get("operator") == {8265} and admitted.get("submitter") == {8265}, admitted
    assert ray_ports | set(range(10002, 20000)) == admitted["ray"], admitted["ray"] ^ ray_ports
    assert 5000 not in admitted["ray"]  # MLflow is the tracking store's (its own policy), not the job's


def test_the_readme_says_what_is_reachable_from_where():
    text = README.read_text()
    header = re.search(r"^\| *service *\| *port *\| *bound to *\| *reachable from *\|$", text,
                       re.MULTILINE | re.IGNORECASE)
    assert header, "docker/README.md lacks the table: service | port | bound to | reachable from"
    rows = text[header.end():].split("\n\n", 1)[0]
    for needle in ("MLflow", "5000", "--allowed-hosts", "GCS", "6379", "8265", "Postgres", "5432"):
        assert needle in rows, needle
    assert "MLFLOW_TRACKING_PASSWORD" in text and "0600" in text  # where a trial's secret comes from
