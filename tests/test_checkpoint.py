"""Checkpoint files: atomic writes, checksums, run identity, clear errors (issue 15.3, 15.6)."""

from __future__ import annotations

import errno
import json
import os
import pickle

import pytest
import torch

from coagents import checkpoint as ckpt
from coagents.checkpoint import (
    CHECKPOINT_NAME,
    checksum,
    clean_temporary,
    load_checkpoint,
    read_checkpoint,
    save_atomic,
)
from coagents.errors import CheckpointError, RunDirError
from coagents.metrics import check_resume_offset
from tests.helpers import TouchPayload

IDENTITY = {"run_id": "a" * 32, "config_hash": "b" * 64}


def state(seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "learner": {"w": torch.randn(3, 4, generator=g), "n": torch.tensor(7)},
        "trainer": {"step": 12, "status": ["running", "done"], "elapsed": 1.5},
        "marker": torch.arange(4096, dtype=torch.float32) * 1.25,  # findable in the file
    }


def test_roundtrip_keeps_every_value_and_the_identity(tmp_path):
    path = save_atomic(state(), tmp_path / CHECKPOINT_NAME, identity=IDENTITY)
    loaded = load_checkpoint(tmp_path, "cpu", identity=IDENTITY)
    assert checksum(loaded) == checksum(state())
    assert torch.equal(loaded["learner"]["w"], state()["learner"]["w"])
    assert read_checkpoint(path)["identity"] == IDENTITY
    # the state is still the file's top level: direct readers keep working
    assert torch.load(path, weights_only=True)["trainer"]["step"] == 12


def test_checksum_sees_every_value():
    base = checksum(state())
    changed = state()
    changed["trainer"]["step"] = 13
    assert checksum(changed) != base
    changed = state()
    changed["learner"]["w"][1, 2] = torch.nextafter(
        changed["learner"]["w"][1, 2], torch.tensor(9.0)
    )
    assert checksum(changed) != base
    changed = state()
    changed["learner"]["n"] = changed["learner"]["n"].to(torch.int32)  # same value, other dtype
    assert checksum(changed) != base


def test_a_flipped_bit_in_tensor_bytes_is_refused(tmp_path):
    path = save_atomic(state(), tmp_path / CHECKPOINT_NAME, identity=IDENTITY)
    data = bytearray(path.read_bytes())
    needle = (torch.arange(4096, dtype=torch.float32) * 1.25)[1000:1004].numpy().tobytes()
    at = data.find(needle)
    assert at > 0
    data[at + 1] ^= 0x10  # torch.load itself loads this without complaint
    path.write_bytes(bytes(data))
    assert torch.load(path, weights_only=True)["marker"][1000] != 1250.0
    with pytest.raises(CheckpointError, match="do not match the checksum"):
        load_checkpoint(tmp_path, identity=IDENTITY)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "is empty"),
        (b"not a checkpoint at all\n" * 10, "is damaged or not a checkpoint"),
        (pickle.dumps({"learner": {}}, protocol=2), "is damaged or not a checkpoint"),
    ],
    ids=["empty", "garbage", "plain-pickle"],
)
def test_empty_or_garbage_checkpoint_gives_one_line_naming_the_file(tmp_path, content, message):
    (tmp_path / CHECKPOINT_NAME).write_bytes(content)
    with pytest.raises(CheckpointError, match=message) as info:
        load_checkpoint(tmp_path)
    assert str(tmp_path / CHECKPOINT_NAME) in str(info.value) and "\n" not in str(info.value)
    assert "weights_only" not in str(info.value)  # torch's advice to reload unsafely: not quoted


def test_truncated_checkpoint_is_refused(tmp_path):
    path = save_atomic(state(), tmp_path / CHECKPOINT_NAME)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="damaged or not a checkpoint"):
        load_checkpoint(tmp_path)


def test_a_pickle_that_runs_code_is_refused_without_running(tmp_path):
    """Issue 10: the refusal quoted torch's advice to reload with weights_only=False, cut short
    at 300 characters before "from a trusted source"; it says why in its own words now."""
    marker = tmp_path / "PWNED"
    torch.save({"learner": TouchPayload(marker)}, tmp_path / CHECKPOINT_NAME)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(tmp_path)
    assert str(info.value) == (
        f"{tmp_path / CHECKPOINT_NAME} holds objects ({os.system.__module__}.system) that a "
        "weights-only load refuses; it was not loaded (nothing in it ran), and it is not safe to "
        "load with weights_only=False unless you made the file yourself; it cannot be resumed"
    )
    assert not marker.exists()


def test_foreign_identity_is_refused(tmp_path):
    save_atomic(state(), tmp_path / CHECKPOINT_NAME, identity={**IDENTITY, "run_id": "c" * 32})
    with pytest.raises(CheckpointError, match="belongs to another run"):
        load_checkpoint(tmp_path, identity=IDENTITY)
    save_atomic(state(), tmp_path / CHECKPOINT_NAME, identity={**IDENTITY, "config_hash": "d"})
    with pytest.raises(CheckpointError, match="belongs to another config"):
        load_checkpoint(tmp_path, identity=IDENTITY)
    save_atomic(state(), tmp_path / CHECKPOINT_NAME)  # no identity at all
    with pytest.raises(CheckpointError, match="carries no run identity"):
        load_checkpoint(tmp_path, identity=IDENTITY)
    assert load_checkpoint(tmp_path)["trainer"]["step"] == 12  # identity=None: not checked


def test_leftover_temporary_files_are_removed_by_the_next_write(tmp_path):
    stale = [tmp_path / f".{CHECKPOINT_NAME}.x{i}.tmp" for i in range(2)]
    for path in stale:
        path.write_bytes(b"half a checkpoint")
    (tmp_path / ".other.tmp").write_text("not ours")
    save_atomic(state(), tmp_path / CHECKPOINT_NAME)
    assert not any(p.exists() for p in stale) and (tmp_path / ".other.tmp").exists()
    assert clean_temporary(tmp_path / CHECKPOINT_NAME) == []


def test_a_full_disk_names_the_checkpoint_and_keeps_the_old_one(tmp_path, monkeypatch):
    path = save_atomic(state(0), tmp_path / CHECKPOINT_NAME)
    before = path.read_bytes()
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, handle):
            self.handle = handle

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.handle.close()

        def write(self, data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(ckpt.os, "fdopen", lambda fd, mode: Full(real_fdopen(fd, mode)))
    with pytest.raises(OSError) as info:
        save_atomic(state(1), path)
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert "No space left on device" in str(info.value)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [CHECKPOINT_NAME]  # no temporary file left


def test_metrics_offset_must_fit_the_table(tmp_path):
    with pytest.raises(RunDirError, match="metrics.jsonl is missing"):
        check_resume_offset(tmp_path, 0)
    (tmp_path / "metrics.jsonl").write_text('{"a": 1}\n{"a": 2}\n')
    check_resume_offset(tmp_path, 9)
    check_resume_offset(tmp_path, 18)
    with pytest.raises(CheckpointError, match="records 622 bytes .* but the table has 18"):
        check_resume_offset(tmp_path, 622)
    with pytest.raises(CheckpointError, match="ends inside a row"):
        check_resume_offset(tmp_path, 5)


def test_checksum_sees_every_key_and_every_shape():
    """The same values under another key (renamed in place), or the same bytes in another
    shape, are another state: a damaged key or shape would load into the wrong slot or
    the wrong layout."""
    base = checksum(state())
    renamed = state()
    renamed["trainer"] = {"steps" if k == "step" else k: v for k, v in renamed["trainer"].items()}
    assert checksum(renamed) != base
    reshaped = state()
    reshaped["learner"]["w"] = reshaped["learner"]["w"].reshape(4, 3)  # (the same 12 floats)
    assert checksum(reshaped) != base


def test_a_checkpoint_of_another_format_version_is_refused_naming_it(tmp_path):
    """A checkpoint whose checksum holds but whose format version is not this one's is not
    read as if it were (its layout may differ): one line naming the file and the version."""
    path = save_atomic(state(), tmp_path / CHECKPOINT_NAME, identity=IDENTITY)
    payload = torch.load(path, weights_only=True)
    payload["_checkpoint"]["version"] = 3
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="has checkpoint format version 3; this version"):
        load_checkpoint(tmp_path, identity=IDENTITY)


def test_the_table_writes_strict_json_and_reads_back_what_a_crash_left(tmp_path):
    """Non-finite figures are written as ``null`` (JSON has no NaN or Infinity: a strict
    reader refuses them); a resumed table is cut back to the offset and goes on from there;
    a last line without its newline (a write cut short) is ignored, the rows before it kept."""
    from coagents.metrics import MetricsTable, read_metrics

    table = MetricsTable(tmp_path)
    table.append([{"a": 1, "x": float("nan")}, {"a": 2, "x": float("inf")}])
    offset = table.offset()
    table.append([{"a": 3, "x": 0.5}, {"a": 30, "x": 0.25}])  # (cut by the resume below)
    table.close()

    def strict(text):
        return json.loads(text, parse_constant=lambda name: pytest.fail(f"wrote {name}"))

    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    assert [strict(line) for line in lines] == [
        {"a": 1, "x": None}, {"a": 2, "x": None}, {"a": 3, "x": 0.5}, {"a": 30, "x": 0.25},
    ]  # fmt: skip
    table = MetricsTable(tmp_path, resume_offset=offset)
    table.append([{"a": 4, "x": -1.0}])
    table.close()
    assert [r["a"] for r in read_metrics(tmp_path)] == [1, 2, 4]
    with open(tmp_path / "metrics.jsonl", "a") as handle:
        handle.write('{"a": 5, "x"')
    assert read_metrics(tmp_path) == [{"a": 1, "x": None}, {"a": 2, "x": None}, {"a": 4, "x": -1.0}]


def test_results_get_the_permissions_the_umask_gives_not_the_temporary_file_s(tmp_path):
    """The temporary file is private (mkstemp: 0600); the file renamed into place gets what
    an ordinary write would (0666 less the umask: 0644 under umask 022), so others sharing
    the results can read them."""
    old = os.umask(0o022)
    try:
        path = ckpt.write_text_atomic("{}\n", tmp_path / "summary.json")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644
