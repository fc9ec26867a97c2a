"""The file store under hostile files, concurrent writers and unusual number types (issue 12)."""

from __future__ import annotations

import contextlib
import json
import os
import stat
import subprocess
import sys
import threading
import time
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import drivers
from drivers import atomic
from drivers.atomic import atomic_write_text
from drivers.calibration import Calibration
from drivers.errors import DriverConfigError, StoreFileError
from drivers.file_store import FileScaleStore

DEFAULTS = tuple(Calibration(1.0, 0.0) for _ in range(9))


def _document(scale: object = 1.0) -> str:
    channels = [{"scale": 1.0, "bias": 0.0}] * 8 + [{"scale": scale, "bias": 0.0}]
    return json.dumps({"format": "accelgw-calibration", "version": 1, "channels": channels})


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\xff\xfe\x00binary", "not UTF-8 text"),
        (b"[" * 200_000 + b"]" * 200_000, "nested too deeply"),
        (_document("SCALE").replace('"SCALE"', "1" * 401).encode(), "channel 8 scale"),
        (_document("SCALE").replace('"SCALE"', "1" * 5001).encode(), "not valid JSON"),
        (_document("SCALE").replace('"SCALE"', "1e400").encode(), "channel 8 scale: value inf"),
    ],
    ids=["binary", "deep-nesting", "401-digits", "5001-digits", "1e400"],
)
def test_hostile_files_raise_store_file_error(tmp_path: Path, content: bytes, message: str) -> None:
    (tmp_path / "cal.json").write_bytes(content)
    with pytest.raises(StoreFileError, match=message):
        FileScaleStore(tmp_path / "cal.json").read_all()


def test_oversized_file_refused_without_reading_it_all(tmp_path: Path) -> None:
    (tmp_path / "cal.json").write_bytes(b" " * (2 * 1024 * 1024))
    with pytest.raises(StoreFileError, match=r"larger than 1048576 bytes"):
        FileScaleStore(tmp_path / "cal.json").read_all()


@settings(suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(content=st.binary(max_size=2048))
def test_arbitrary_bytes_give_a_calibration_or_store_file_error(
    tmp_path: Path, content: bytes
) -> None:
    path = tmp_path / "cal.json"
    path.write_bytes(content)
    try:
        calibrations = FileScaleStore(path).read_all()
    except StoreFileError:
        return
    assert len(calibrations) == 9


@pytest.mark.slow
@settings(suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    document=st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
        lambda inner: st.lists(inner, max_size=10) | st.dictionaries(st.text(max_size=8), inner),
        max_leaves=40,
    ),
    scale=st.one_of(st.integers(), st.floats(), st.text(max_size=4), st.none()),
)
def test_arbitrary_json_gives_a_calibration_or_store_file_error(
    tmp_path: Path, document: object, scale: object
) -> None:
    path = tmp_path / "cal.json"
    for text in (json.dumps(document), _document(scale)):
        path.write_text(text)
        with contextlib.suppress(StoreFileError):
            FileScaleStore(path).read_all()


# ------------------------------------------------------------------ concurrent writers
def test_four_threads_fifty_writes_each_lose_nothing(tmp_path: Path) -> None:
    store_path = tmp_path / "cal.json"
    FileScaleStore(store_path).create(DEFAULTS)
    errors: list[BaseException] = []
    start = threading.Barrier(4)

    def writer(channel: int) -> None:
        store = FileScaleStore(store_path)  # its own instance, as a second program would have
        start.wait()
        try:
            for step in range(1, 51):
                store.write(channel, scale=1.0 + step / 1000.0)
        except BaseException as error:  # collected and asserted below
            errors.append(error)

    threads = [threading.Thread(target=writer, args=(c,)) for c in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(120.0)
    assert errors == []
    final = FileScaleStore(store_path).read_all()
    assert [c.scale for c in final[:4]] == [1.05] * 4
    assert final[4:] == DEFAULTS[4:]


_WRITER = """
import sys
from drivers.file_store import FileScaleStore
store = FileScaleStore(sys.argv[1])
channel = int(sys.argv[2])
sys.stdin.readline()  # both processes start writing together
for step in range(1, 51):
    store.write(channel, scale=2.0 + step / 1000.0)
"""


def test_two_processes_lose_nothing(tmp_path: Path) -> None:
    store_path = tmp_path / "cal.json"
    FileScaleStore(store_path).create(DEFAULTS)
    root = Path(drivers.__file__).resolve().parent.parent
    env = {**os.environ, "PYTHONPATH": str(root)}
    workers = [
        subprocess.Popen(
            [sys.executable, "-c", _WRITER, str(store_path), str(channel)],
            stdin=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
        )
        for channel in (0, 1)
    ]
    for worker in workers:
        assert worker.stdin is not None
        worker.stdin.write(b"go\n")
        worker.stdin.flush()
    results = [worker.communicate(timeout=120.0) for worker in workers]
    assert [worker.returncode for worker in workers] == [0, 0], results
    final = FileScaleStore(store_path).read_all()
    assert [c.scale for c in final[:2]] == [2.05, 2.05]
    assert final[2:] == DEFAULTS[2:]


# ------------------------------------------------------------------ number types
@pytest.mark.parametrize(
    "scale",
    [np.float32(1.5), np.float64(1.25), np.int64(2), np.int8(3), Fraction(3, 2), 2],
    ids=lambda v: type(v).__name__,
)
def test_any_real_number_type_is_accepted(tmp_path: Path, scale: object) -> None:
    store = FileScaleStore(tmp_path / "cal.json")
    store.create(DEFAULTS)
    written = store.write(3, scale=scale, bias=np.float32(-0.5))  # type: ignore[arg-type]
    assert written == Calibration(float(scale), -0.5)  # type: ignore[arg-type]
    assert type(written.scale) is float


@pytest.mark.parametrize("scale", [True, np.bool_(True), complex(1, 0), "1.0", None])
def test_bool_and_non_real_refused(tmp_path: Path, scale: object) -> None:
    store = FileScaleStore(tmp_path / "cal.json")
    store.create(DEFAULTS)
    if scale is None:
        store.write(0, scale=None, bias=0.0)  # None means "leave it"
        return
    with pytest.raises(DriverConfigError, match="scale: expected a real number, got"):
        store.write(0, scale=scale)  # type: ignore[arg-type]


# ------------------------------------------------------------------ atomic_write_text
def test_atomic_write_keeps_mode(tmp_path: Path) -> None:
    path = tmp_path / "cal.json"
    path.write_text("old")
    os.chmod(path, 0o644)
    atomic_write_text(path, "new")
    assert path.read_text() == "new"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    os.chmod(path, 0o640)
    atomic_write_text(path, "newer")
    assert stat.S_IMODE(path.stat().st_mode) == 0o640


def test_atomic_write_new_file_follows_umask(tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "fresh.json", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "fresh.json").stat().st_mode) == 0o640


@pytest.mark.skipif(os.geteuid() != 0, reason="only root can give a file to another owner")
def test_atomic_write_keeps_owner(tmp_path: Path) -> None:
    path = tmp_path / "cal.json"
    path.write_text("old")
    os.chown(path, 12345, 23456)
    atomic_write_text(path, "new")
    after = path.stat()
    assert (after.st_uid, after.st_gid) == (12345, 23456)


def test_atomic_write_refuses_to_take_over_a_file_it_cannot_chown(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "cal.json"
    path.write_text("old")
    real_stat = os.stat_result
    mine = path.stat()
    foreign = real_stat((*mine[:4], mine.st_uid + 1, *mine[5:]))  # as if owned by another user

    def refuse_chown(fd: int, uid: int, gid: int) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(Path, "stat", lambda self, **kw: foreign)
    monkeypatch.setattr(os, "fchown", refuse_chown)
    with pytest.raises(StoreFileError, match=r"cannot write: .*Operation not permitted"):
        atomic_write_text(path, "new")
    monkeypatch.undo()
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.json"]


def test_atomic_write_through_a_symlink_replaces_the_target(tmp_path: Path) -> None:
    real_dir = tmp_path / "real"
    real_dir.mkdir()
    target = real_dir / "cal.json"
    target.write_text("old")
    os.chmod(target, 0o644)
    link = tmp_path / "cal.json"
    link.symlink_to(target)
    atomic_write_text(link, "new")
    assert link.is_symlink()
    assert target.read_text() == "new"
    assert stat.S_IMODE(target.stat().st_mode) == 0o644
    assert sorted(p.name for p in real_dir.iterdir()) == ["cal.json"]


def test_file_store_through_a_symlink(tmp_path: Path) -> None:
    target = tmp_path / "target.json"
    FileScaleStore(target).create(DEFAULTS)
    link = tmp_path / "cal.json"
    link.symlink_to(target)
    FileScaleStore(link).write(0, scale=2.0)
    assert link.is_symlink()
    assert FileScaleStore(target).read(0) == Calibration(2.0, 0.0)


def test_a_killed_writers_temporary_file_is_removed_by_the_next_write(tmp_path: Path) -> None:
    target = tmp_path / "cal.json"
    target.write_text("old", encoding="utf-8")
    stale = tmp_path / ".cal.json.abc123.tmp"  # what mkstemp left before a kill -9
    fresh = tmp_path / ".cal.json.def456.tmp"  # a write in progress elsewhere: left alone
    other = tmp_path / ".other.json.ghi789.tmp"  # another file's: not ours
    for leftover in (stale, fresh, other):
        leftover.write_text("partial", encoding="utf-8")
    old = time.time() - 2 * atomic.STALE_TEMPORARY_S
    os.utime(stale, (old, old))
    os.utime(other, (old, old))
    atomic.atomic_write_text(target, "new")
    assert target.read_text(encoding="utf-8") == "new"
    assert not stale.exists()
    assert fresh.exists() and other.exists()
