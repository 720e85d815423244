"""Checkpoint files: atomic, checksummed, tied to their run, loaded without running code.

A checkpoint file holds the trainer's state (a dict of tensors and plain
containers) with one more key, ``"_checkpoint"``::

    {..., "_checkpoint": {"format": "coagents-checkpoint", "version": 2,
                          "identity": {"run_id": ..., "config_hash": ...} or None,
                          "checksum": "<blake2b of the rest of the dict>"}}

so ``torch.load(path, weights_only=True)["trainer"]`` still reads it directly.

- **Atomic**: the file is serialised in memory, written to a temporary file
  next to the target, flushed to disk and renamed over the old checkpoint
  (``os.replace`` is atomic on POSIX and Windows), so a crash or a full disk
  in the middle of a save leaves the previous checkpoint intact. Temporary
  files left by killed writes are removed at the next successful write.
- **No code on load**: ``torch.load(weights_only=True)``; checkpoints hold only
  tensors and plain Python containers.
- **Checksum**: over every tensor's dtype, shape and bytes and every other
  value, in order; a flipped bit anywhere in the state fails the load with a
  clear error instead of resuming from silently wrong weights.
- **Identity**: ``save_atomic(state, path, identity=...)`` stores the run's id
  and config hash; ``load_checkpoint(run_dir, device, identity=...)`` refuses a
  checkpoint whose identity differs (a checkpoint copied in from another run,
  or one written under another config). ``identity=None`` skips that check.

Errors are :class:`~coagents.errors.CheckpointError` (one line, naming the
file); a failed write raises ``OSError`` naming the checkpoint (not the
temporary file), e.g. ``[Errno 28] No space left on device``.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import re
import tempfile
from pathlib import Path
from typing import Any

import torch

from coagents.errors import CheckpointError

CHECKPOINT_NAME = "checkpoint.pt"
FORMAT, VERSION = "coagents-checkpoint", 2
META = "_checkpoint"


# -- checksum ---------------------------------------------------------------------------------
def checksum(state: Any) -> str:
    """A digest of ``state``'s contents (tensors by dtype, shape and bytes; other values by repr).

    The same for a state before saving and after loading it on any device.
    """
    digest = hashlib.blake2b(digest_size=32)
    _feed(digest, state)
    return digest.hexdigest()


def _feed(digest, value: Any) -> None:
    if isinstance(value, torch.Tensor):
        tensor = value.detach()
        digest.update(f"T{tensor.dtype}{tuple(tensor.shape)}".encode())
        if tensor.numel():
            flat = tensor.cpu().contiguous().reshape(-1).view(torch.uint8)
            digest.update(flat.numpy().tobytes())
    elif isinstance(value, dict):
        digest.update(f"D{len(value)}".encode())
        for key, item in value.items():
            _feed(digest, key)
            _feed(digest, item)
    elif isinstance(value, list | tuple):
        digest.update(f"{type(value).__name__[0]}{len(value)}".encode())
        for item in value:
            _feed(digest, item)
    else:
        digest.update(f"V{type(value).__name__}:{value!r};".encode())


# -- writing ----------------------------------------------------------------------------------
def save_atomic(state: dict, path: str | Path, identity: dict | None = None) -> Path:
    """Save ``state`` (a dict) to ``path`` atomically, with its checksum and ``identity``.

    Returns the path.

    Raises:
        OSError: naming ``path`` when the file cannot be written (the old
            checkpoint, if any, is untouched).
    """
    if not isinstance(state, dict) or META in state:
        raise TypeError(f"save_atomic saves a dict without a {META!r} key, got {type(state)}")
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "identity": dict(identity) if identity is not None else None,
        "checksum": checksum(state),
    }
    buffer = io.BytesIO()
    torch.save({**state, META: meta}, buffer)
    return write_bytes_atomic(buffer.getbuffer(), Path(path))


def write_text_atomic(text: str, path: str | Path) -> Path:
    """Write ``text`` to ``path`` atomically (for summaries and other result files)."""
    return write_bytes_atomic(text.encode(), Path(path))


def write_bytes_atomic(data: bytes | memoryview, path: str | Path) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename); returns the path.

    Raises:
        OSError: naming ``path`` (not the temporary file) when it cannot be written.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as error:
        raise OSError(error.errno, error.strerror, str(path)) from None
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; results are not
        os.replace(tmp, path)
    except BaseException as error:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(error, OSError):
            raise OSError(error.errno, error.strerror, str(path)) from None
        raise
    _fsync_directory(path.parent)
    clean_temporary(path)
    return path


def clean_temporary(path: str | Path) -> list[Path]:
    """Remove temporary files that killed writes of ``path`` left behind; returns them."""
    path = Path(path)
    removed = []
    for stale in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            stale.unlink()
            removed.append(stale)
        except OSError:
            pass  # a read-only directory: leave it, the checkpoint itself is fine
    return removed


def _fsync_directory(directory: Path) -> None:
    """Make the rename durable (POSIX); a no-op where directories cannot be opened."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# -- reading ----------------------------------------------------------------------------------
def checkpoint_path(path: str | Path) -> Path:
    """``path`` itself, or ``path/checkpoint.pt`` when ``path`` is a run directory."""
    path = Path(path)
    return path / CHECKPOINT_NAME if path.is_dir() else path


def read_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> dict[str, Any]:
    """``{"identity", "checksum", "state"}`` of a checkpoint, its checksum verified.

    A file written before checkpoints carried a checksum (a bare state) comes
    back with identity and checksum ``None``.

    Raises:
        FileNotFoundError: naming the path when there is no checkpoint.
        CheckpointError: when the file is empty, not a checkpoint, or damaged.
    """
    path = checkpoint_path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    if path.stat().st_size == 0:
        raise CheckpointError(
            f"{path} is empty (its write was cut off); it cannot be resumed: start the run again"
        )
    try:
        payload = torch.load(path, map_location=device, weights_only=True)
    except Exception as error:  # zip, pickle and weights_only errors all mean "not loadable"
        raise CheckpointError(
            f"{not_loadable(path, error, 'checkpoint')}; it cannot be resumed"
        ) from None
    meta = payload.pop(META, None) if isinstance(payload, dict) else None
    if not (isinstance(meta, dict) and meta.get("format") == FORMAT):
        return {"identity": None, "checksum": None, "state": payload}
    if meta.get("version") != VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format version {meta.get('version')!r}; this version of "
            f"coagents reads version {VERSION}"
        )
    if checksum(payload) != meta.get("checksum"):
        raise CheckpointError(
            f"{path} is damaged: its contents do not match the checksum written with them "
            "(a flipped bit or a partial copy); it cannot be resumed"
        )
    return {"identity": meta.get("identity"), "checksum": meta["checksum"], "state": payload}


def not_loadable(path: str | Path, error: Exception, what: str) -> str:
    """Why ``torch.load(path, weights_only=True)`` failed, in our words, for one line.

    A file holding pickled objects gets its own message: torch's advises
    reloading with ``weights_only=False``, which would run whatever the file
    holds; that is safe only for a file you made yourself.
    """
    text = " ".join(str(error).split())
    if isinstance(error, pickle.UnpicklingError) and "Weights only load failed" in text:
        named = re.search(r"GLOBAL ([\w.]+)", text)
        if named:
            return (
                f"{path} holds objects ({named.group(1)}) that a weights-only load refuses; it "
                "was not loaded (nothing in it ran), and it is not safe to load with "
                "weights_only=False unless you made the file yourself"
            )
        detail = re.search(r"WeightsUnpickler error: (.*?) Check the documentation", text)
        reason = detail.group(1) if detail else "unreadable"
        return f"{path} is damaged or not a {what} (a weights-only load found: {reason})"
    return f"{path} is damaged or not a {what} ({type(error).__name__}: {text[:300]})"


def check_identity(found: dict | None, expected: dict, path: str | Path) -> None:
    """Raise :class:`CheckpointError` unless ``found`` agrees with ``expected`` on every key."""
    if found is None:
        raise CheckpointError(
            f"{path} carries no run identity (it was written by an older coagents, or not by "
            "train.py), so it cannot be checked against this run; it cannot be resumed"
        )
    for key, value in expected.items():
        if found.get(key) != value:
            what = "another run" if key == "run_id" else "another config"
            raise CheckpointError(
                f"{path} belongs to {what} ({key} {found.get(key)!r}, this run's is {value!r}); "
                "resuming it would mix two runs in one table"
            )


def load_checkpoint(
    path: str | Path, device: str | torch.device = "cpu", identity: dict | None = None
) -> dict[str, Any]:
    """Load the state saved by :func:`save_atomic` (``weights_only=True``, checksum verified).

    ``path`` may be the file or the run directory holding ``checkpoint.pt``.
    With ``identity``, the checkpoint must carry the same values for its keys.

    Raises:
        FileNotFoundError: naming the path when there is no checkpoint.
        CheckpointError: when it is empty, damaged, not a checkpoint, or
            (with ``identity``) from another run or config.
    """
    payload = read_checkpoint(path, device)
    if identity is not None:
        check_identity(payload["identity"], identity, checkpoint_path(path))
    return payload["state"]
