"""The file-backed scale-factor store: exact round trip, validation, atomic replacement."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from drivers.calibration import Calibration
from drivers.errors import DriverConfigError, StoreFileError
from drivers.file_store import FileScaleStore

DEFAULTS = tuple(Calibration(1.0 + i / 7, -0.1 * i) for i in range(9))


def test_create_write_read_back_exact(tmp_path: Path) -> None:
    store = FileScaleStore(tmp_path / "cal.json")
    store.create(DEFAULTS)
    assert store.read_all() == DEFAULTS
    scale = 1.0000123456789012  # needs every bit of a double
    assert store.write(4, scale=scale) == Calibration(scale, DEFAULTS[4].bias)
    assert store.write(4, bias=0.25) == Calibration(scale, 0.25)
    again = FileScaleStore(tmp_path / "cal.json").read_all()
    assert again[4] == Calibration(scale, 0.25)
    assert again[:4] == DEFAULTS[:4] and again[5:] == DEFAULTS[5:]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".cal.json.lock", "cal.json"]  # no temp


def test_refused_write_leaves_the_file_unchanged(tmp_path: Path) -> None:
    store = FileScaleStore(tmp_path / "cal.json")
    store.create(DEFAULTS)
    before = (tmp_path / "cal.json").read_bytes()
    with pytest.raises(DriverConfigError, match=r"channel 2 scale: value 0.0 outside \[0.001"):
        store.write(2, scale=0.0)
    with pytest.raises(DriverConfigError, match="channel 2 bias: value nan outside"):
        store.write(2, bias=float("nan"))
    with pytest.raises(DriverConfigError, match=r"channel: value 9 outside 0\.\.8"):
        store.write(9, scale=1.0)
    with pytest.raises(DriverConfigError, match="scale: expected a real number, got '1'"):
        store.write(0, scale="1")  # type: ignore[arg-type]
    assert (tmp_path / "cal.json").read_bytes() == before


def test_failed_rename_keeps_old_content_and_removes_temp(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = FileScaleStore(tmp_path / "cal.json")
    store.create(DEFAULTS)

    def broken_replace(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(StoreFileError, match=r"cannot write: .*No space left"):
        store.write(0, scale=2.0)
    monkeypatch.undo()
    assert store.read_all() == DEFAULTS
    assert sorted(p.name for p in tmp_path.iterdir()) == [".cal.json.lock", "cal.json"]


def test_data_and_directory_are_synced_before_and_after_rename(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = FileScaleStore(tmp_path / "cal.json")
    store.create(DEFAULTS)
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        kind = "dir" if os.path.isdir(os.readlink(f"/proc/self/fd/{fd}")) else "file"
        events.append(f"fsync-{kind}")
        real_fsync(fd)

    def replace(src: str, dst: str) -> None:
        events.append("rename")
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    store.write(1, scale=3.0)
    assert events == ["fsync-file", "rename", "fsync-dir"]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("not json", "not valid JSON"),
        ("[]", "expected a JSON object"),
        ('{"format": "other", "version": 1, "channels": []}', "format 'other'"),
        ('{"format": "accelgw-calibration", "version": 2, "channels": []}', "version 2"),
        ('{"format": "accelgw-calibration", "version": 1, "channels": []}', "expected 9 entries"),
    ],
)
def test_bad_files_rejected(tmp_path: Path, content: str, message: str) -> None:
    (tmp_path / "cal.json").write_text(content)
    with pytest.raises(StoreFileError, match=message):
        FileScaleStore(tmp_path / "cal.json").read_all()


def test_out_of_range_value_in_file_rejected(tmp_path: Path) -> None:
    document = {
        "format": "accelgw-calibration",
        "version": 1,
        "channels": [{"scale": 1.0, "bias": 0.0}] * 8 + [{"scale": -1.0, "bias": 0.0}],
    }
    (tmp_path / "cal.json").write_text(json.dumps(document))
    with pytest.raises(StoreFileError, match=r"channel 8 scale: value -1\.0 outside"):
        FileScaleStore(tmp_path / "cal.json").read_all()


def test_missing_file_and_create_guard(tmp_path: Path) -> None:
    store = FileScaleStore(tmp_path / "cal.json")
    with pytest.raises(StoreFileError, match="cannot read"):
        store.read_all()
    store.create(DEFAULTS)
    with pytest.raises(StoreFileError, match="exists"):
        store.create(DEFAULTS)
    store.create(DEFAULTS[::-1], overwrite=True)
    assert store.read(0) == DEFAULTS[8]
    with pytest.raises(DriverConfigError, match="n_channels: value 0"):
        FileScaleStore(tmp_path / "x.json", 0)
