"""The represent phase's artifacts on disk: the encoder ``z = f(s)`` (which the goal phase rebuilds
without the represent config) and a fitted GMM (which a later run scores negatives with).

An encoder is a directory of two files::

    params.msgpack   the encoder's parameters (``representation.encoder.to_state_dict``: the network's
                     Dense_i kernels and biases, the input mean and std, the tanh flag), flax msgpack
    manifest.json    format and version; ``architecture`` (obs_dim, hidden, z_dim, tanh);
                     ``normalisation`` (the dataset mean and std f divides by); ``dataset`` (the reference
                     it was trained on, its run, size and the sha256 of its manifest); ``learner`` (method
                     and its config); ``seed``; ``sha256`` and ``size`` of params.msgpack

:func:`load_encoder` checks the manifest's shape, the parameters' size and hash, and that the restored
arrays agree with the manifest's architecture and normalisation; any mismatch is one
:class:`EncoderCorrupt` naming the file. msgpack restores plain arrays and dicts only (no pickle), so an
encoder from an untrusted path cannot execute code. Writes go to temporary names, are fsynced and
renamed, so a crash leaves the previous artifact or the new one.

A GMM is ``model.npz`` (``GaussianMixtureArrays.to_arrays``, read back with ``allow_pickle=False``) and a
``manifest.json`` (format ``gcpi-gmm``: the grid point, its BIC, every grid point's BIC, the dataset,
sha256 and size of the archive), checked the same way (:class:`GMMCorrupt`).
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np

from gcpi._durable import FileCorrupt, check_file, fsync_dir, sha256_file
from gcpi.algorithms.representation import encoder
from gcpi.algorithms.representation.encoder import EncoderParams
from gcpi.algorithms.representation.gmm import GaussianMixtureArrays

FORMAT = "gcpi-encoder"
VERSION = 1
PARAMS, MANIFEST = "params.msgpack", "manifest.json"
_MAX_MANIFEST_BYTES = 4 << 20
_MAX_PAYLOAD_BYTES = 1 << 32  # a full-covariance GMM of 500 x 29 x 29 is ~7 MB
GMM_FORMAT, GMM_ARRAYS = "gcpi-gmm", "model.npz"
# what reading a payload of the wrong content raises (msgpack, flax's restore, np.load of a zip)
_UNREADABLE = (ValueError, TypeError, KeyError, AttributeError, IndexError, EOFError, zipfile.BadZipFile)


class EncoderCorrupt(FileCorrupt):
    """An encoder artifact is incomplete, damaged or inconsistent; ``path`` names the file at fault."""

    kind = "encoder file"


class GMMCorrupt(FileCorrupt):
    """A GMM artifact is incomplete, damaged or inconsistent; ``path`` names the file at fault."""

    kind = "GMM file"


def _write_synced(path: Path, data: bytes) -> None:
    """``data`` at ``path`` by a temporary sibling, fsynced, renamed into place."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_encoder(directory: str | os.PathLike, params: EncoderParams, metadata: Mapping[str, Any]) -> Path:
    """Write ``params`` and a manifest (``metadata`` adds ``dataset``, ``learner``, ``seed``, ...) to ``directory``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = encoder.to_state_dict(params)
    _write_synced(directory / PARAMS, flax.serialization.msgpack_serialize(state))
    manifest = {
        "format": FORMAT, "version": VERSION, **dict(metadata),
        "architecture": encoder.architecture(params),
        "normalisation": {"mean": state["mean"].tolist(), "std": state["std"].tolist()},
        "sha256": sha256_file(directory / PARAMS), "size": (directory / PARAMS).stat().st_size,
    }
    _write_synced(directory / MANIFEST, json.dumps(manifest, indent=1).encode())
    fsync_dir(directory)
    return directory


def read_manifest(directory: str | os.PathLike, fmt: str = FORMAT,
                  error: type[FileCorrupt] | None = None) -> dict[str, Any]:
    """An artifact's manifest of format ``fmt``, checked for shape (not yet against its payload)."""
    error = error or EncoderCorrupt
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"no {fmt} artifact at {directory} (missing {MANIFEST})")
    if path.stat().st_size > _MAX_MANIFEST_BYTES:
        raise error(path, f"larger than {_MAX_MANIFEST_BYTES} bytes: not a {fmt} manifest")
    try:
        manifest = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise error(path, f"not JSON ({err})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != fmt:
        raise error(path, f"not a {fmt} manifest")
    if manifest.get("version") != VERSION:
        raise error(path, f"version {manifest.get('version')!r}; this gcpi reads version {VERSION}")
    if not (isinstance(manifest.get("sha256"), str) and isinstance(manifest.get("size"), int)):
        raise error(path, "needs sha256 and size")
    return manifest


def _checked_payload(directory: Path, name: str, manifest: Mapping[str, Any], error: type[FileCorrupt]) -> Path:
    """The payload file ``name``, after its size and sha256 matched the manifest's."""
    path = directory / name
    if manifest["size"] > _MAX_PAYLOAD_BYTES:
        raise error(directory / MANIFEST, f"names a {name} of {manifest['size']} bytes: not an artifact of gcpi's")
    check_file(path, manifest["size"], manifest["sha256"], error)
    return path


def load_encoder(directory: str | os.PathLike) -> tuple[EncoderParams, dict[str, Any]]:
    """``(params, manifest)`` of the artifact at ``directory``: ``encoder.encode(params, obs)`` is ``f``."""
    directory = Path(directory)
    manifest = read_manifest(directory)
    if not (isinstance(manifest.get("architecture"), dict) and isinstance(manifest.get("normalisation"), dict)):
        raise EncoderCorrupt(directory / MANIFEST, "needs architecture and normalisation")
    path = _checked_payload(directory, PARAMS, manifest, EncoderCorrupt)
    try:
        state = flax.serialization.msgpack_restore(path.read_bytes())
        params = encoder.from_state_dict(state)
        arch = encoder.architecture(params)
    except _UNREADABLE as err:  # a well-hashed file of the wrong content: say so, once
        raise EncoderCorrupt(path, f"not encoder parameters ({type(err).__name__}: {err})") from None
    _check_agrees(path, params, arch, manifest)
    return params, manifest


def _check_agrees(path: Path, params: EncoderParams, arch: dict[str, Any], manifest: Mapping[str, Any]) -> None:
    """The restored parameters have the manifest's architecture and normalisation."""
    if arch != manifest["architecture"]:
        raise EncoderCorrupt(path, f"architecture {arch} differs from the manifest's {manifest['architecture']}")
    norm = manifest["normalisation"]
    for name in ("mean", "std"):
        recorded = np.asarray(norm.get(name), np.float32)
        if recorded.shape != getattr(params, name).shape or not np.array_equal(recorded, getattr(params, name)):
            raise EncoderCorrupt(path, f"input {name} differs from the manifest's normalisation")
    if not all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(params.net)):
        raise EncoderCorrupt(path, "non-finite weights")


# -- the GMM ----------------------------------------------------------------------------------------


def save_gmm(directory: str | os.PathLike, model: GaussianMixtureArrays, metadata: Mapping[str, Any]) -> Path:
    """Write ``model`` (arrays, no pickle) and a manifest (``metadata``: grid point, BICs, dataset) to ``directory``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    np.savez(buffer, **model.to_arrays())
    _write_synced(directory / GMM_ARRAYS, buffer.getvalue())
    manifest = {"format": GMM_FORMAT, "version": VERSION, **dict(metadata),
                "n_components": model.n_components, "covariance_type": model.covariance_type,
                "n_features": model.n_features,
                "sha256": sha256_file(directory / GMM_ARRAYS), "size": (directory / GMM_ARRAYS).stat().st_size}
    _write_synced(directory / MANIFEST, json.dumps(manifest, indent=1).encode())
    fsync_dir(directory)
    return directory


def load_gmm(directory: str | os.PathLike) -> tuple[GaussianMixtureArrays, dict[str, Any]]:
    """``(model, manifest)`` of the GMM artifact at ``directory``, its archive's hash checked."""
    directory = Path(directory)
    manifest = read_manifest(directory, GMM_FORMAT, GMMCorrupt)
    path = _checked_payload(directory, GMM_ARRAYS, manifest, GMMCorrupt)
    try:
        with np.load(path, allow_pickle=False) as archive:
            model = GaussianMixtureArrays.from_arrays(archive)
    except _UNREADABLE as err:
        raise GMMCorrupt(path, f"not GMM arrays ({type(err).__name__}: {err})") from None
    return model, manifest
