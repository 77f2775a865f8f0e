from pathlib import Path

import pytest
import torch

from cntrain.core import checkpoint


def test_failed_write_keeps_old_file_and_no_temp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "ck.pt"
    checkpoint.atomic_save({"format": checkpoint.FORMAT, "version": checkpoint.VERSION, "v": 1}, path)

    def broken_save(obj: object, f: object) -> None:
        f.write(b"half a file")  # type: ignore[attr-defined]
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        checkpoint.atomic_save({"v": 2}, path)
    monkeypatch.undo()
    assert checkpoint.read_checkpoint(path)["v"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["ck.pt"]


def test_version_mismatch(tmp_path: Path) -> None:
    torch.save({"format": checkpoint.FORMAT, "version": 99}, tmp_path / "new.pt")
    with pytest.raises(ValueError, match="version 99"):
        checkpoint.read_checkpoint(tmp_path / "new.pt")


def test_atomic_text(tmp_path: Path) -> None:
    checkpoint.atomic_write_text(tmp_path / "sub" / "a.txt", "hello")
    assert (tmp_path / "sub" / "a.txt").read_text() == "hello"


def test_written_files_are_readable_by_others(tmp_path: Path) -> None:
    checkpoint.atomic_write_text(tmp_path / "r.json", "{}")
    assert (tmp_path / "r.json").stat().st_mode & 0o044 == 0o044
