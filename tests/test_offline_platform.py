"""The offline phase through the platform: bad input found once a run reads it is exit 2 at its key."""

from test_offline import _ant_encoder, corridor  # noqa: F401 (a fixture)

from gcpi.platform.cli import EXIT_CONFIG, main


def test_bad_input_from_the_command_line_is_exit_2_at_the_key(corridor, tmp_path, capsys):  # noqa: F811
    """An encoder of another state size (found once the run reads it), no sampled actions, a beta <= 0."""
    ds, _ = corridor
    bad_encoder = tmp_path / "ant_encoder"
    _ant_encoder(bad_encoder)
    base = (f"phase: offline\nenv: {{agent: point, maze: umaze}}\ndata: {{dataset: {ds.root}}}\n"
            f"offline: {{epochs: 1}}\n")
    cases = {"goal.encoder": f"goal: {{reward: encoder, encoder: {bad_encoder}}}\n",
             "cql.n_actions": "cql: {n_actions: 0}\n", "iql.beta": "iql: {beta: 0}\n"}
    for key, text in cases.items():
        path = tmp_path / f"{key}.yaml"
        path.write_text(base + text)
        assert main(["run", str(path), "--workdir", str(tmp_path / "w"), "--no-progress"]) == EXIT_CONFIG, key
        lines = capsys.readouterr().err.strip().splitlines()
        assert key in lines[-1] and str(path) in lines[-1], lines
