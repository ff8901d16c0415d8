"""Export a gcpi dataset to Minari, so others can load it with their tools (extra ``minari``)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import gymnasium as gym
import numpy as np

from gcpi.data.store import Dataset


@contextlib.contextmanager
def _minari_root(root: str | os.PathLike | None) -> Iterator[None]:
    """Point Minari at ``root`` (it reads MINARI_DATASETS_PATH) for the duration of the block."""
    if root is None:
        yield
        return
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(root).resolve())
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def export_minari(
    dataset: Dataset | str | os.PathLike,
    dataset_id: str,
    *,
    minari_root: str | os.PathLike | None = None,
    algorithm_name: str = "gcpi explore",
    author: str | None = None,
    description: str | None = None,
):
    """Write every episode of ``dataset`` as a Minari dataset ``dataset_id``; returns the MinariDataset.

    Observations are the L+1 states of each episode (``obs`` then the last ``next_obs``); the
    escape and flip flags travel as per-step infos (False at the reset state).
    """
    try:
        import minari
        from minari.data_collector import EpisodeBuffer
    except ImportError as err:  # pragma: no cover - exercised only without the extra
        raise ImportError("Minari export needs the optional extra: pip install 'gcpi[minari]'") from err

    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    buffers = []
    for position in range(ds.n_episodes):
        ep = ds.episode(position)
        flags = {k: np.concatenate([[False], np.asarray(ep[k], bool)]) for k in ("escaped", "flipped")}
        buffers.append(EpisodeBuffer(
            id=position,
            observations=np.concatenate([ep["obs"], ep["next_obs"][-1:]]).astype(np.float32),
            actions=np.asarray(ep["action"], np.float32),
            rewards=np.asarray(ep["reward"], np.float64),
            terminations=np.asarray(ep["terminated"], bool),
            truncations=np.asarray(ep["truncated"], bool),
            infos=flags,
        ))
    obs_space = gym.spaces.Box(-np.inf, np.inf, shape=(ds.obs_dim,), dtype=np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, shape=(ds.act_dim,), dtype=np.float32)
    env = ds.manifest.get("env", {})
    with _minari_root(minari_root):
        return minari.create_dataset_from_buffers(
            dataset_id=dataset_id,
            buffer=buffers,
            algorithm_name=algorithm_name,
            author=author,
            description=description or f"gcpi dataset exported from {ds.root} (env: {env or 'unknown'})",
            observation_space=obs_space,
            action_space=act_space,
        )
