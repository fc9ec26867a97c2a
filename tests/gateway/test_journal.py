"""The write-back journal: durable appends, monotonic seq, torn lines, damage, one writer."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway import cli
from gateway import journal as journal_module
from gateway.cli import UsageError
from gateway.commands.journal import journal_path_from_args
from gateway.journal import Journal, JournalError, read_journal


def lines_of(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines()


def test_append_adds_seq_and_time_and_returns_the_record(tmp_path: Path) -> None:
    path = tmp_path / "journal.jsonl"
    with Journal(path) as journal:
        first = journal.append({"kind": "exclude", "sensor": 3})
        second = journal.append({"kind": "include", "sensor": 3})
    assert first["seq"] == 1 and second["seq"] == 2
    assert first["time"].endswith("+00:00") and "T" in first["time"]
    assert [json.loads(line) for line in lines_of(path)] == [first, second]
    contents = read_journal(path)
    assert contents.records == [first, second]
    assert (contents.torn_lines, contents.errors, contents.ends_torn) == (0, [], False)


def test_seq_keeps_growing_across_restarts(tmp_path: Path) -> None:
    path = tmp_path / "journal.jsonl"
    for _ in range(3):
        with Journal(path) as journal:
            journal.append({"kind": "policy"})
    assert [r["seq"] for r in read_journal(path).records] == [1, 2, 3]
    with Journal(path) as journal:
        assert journal.last_seq == 3


def test_every_append_is_fsynced_and_a_new_file_syncs_its_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    synced: list[int] = []
    directories: list[Path] = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd))[1])
    real_dir_sync = journal_module._fsync_directory
    monkeypatch.setattr(
        journal_module,
        "_fsync_directory",
        lambda d: (directories.append(d), real_dir_sync(d))[1],
    )
    path = tmp_path / "journal.jsonl"
    journal = Journal(path)
    assert directories == [tmp_path]
    before = len(synced)
    journal.append({"kind": "policy"})
    journal.append({"kind": "policy"})
    assert len(synced) - before == 2
    journal.close()
    Journal(path).close()  # an existing file: no directory sync needed
    assert directories == [tmp_path]


def test_torn_last_line_is_tolerated_and_the_next_append_starts_a_fresh_line(
    tmp_path: Path,
) -> None:
    path = tmp_path / "journal.jsonl"
    with Journal(path) as journal:
        journal.append({"kind": "intent", "id": 1})
    with path.open("ab") as handle:  # a crash in the middle of the next append
        handle.write(b'{"seq":2,"time":"2026-01-01T00:00:00.000+00:00","kind":"res')
    contents = read_journal(path)
    assert (len(contents.records), contents.torn_lines, contents.errors) == (1, 1, [])
    assert contents.ends_torn and contents.tail_torn
    with Journal(path) as journal:
        written = journal.append({"kind": "result", "id": 1})
    assert written["seq"] == 3  # the torn record's line got seq 2 (it names line 2)
    lines = lines_of(path)
    assert lines[1].endswith('"kind":"res')  # the fragment is kept, alone on its line
    assert json.loads(lines[2])["kind"] == "torn" and json.loads(lines[2])["line"] == 2
    assert json.loads(lines[3]) == written
    again = read_journal(path)
    assert (again.torn_lines, again.errors, again.ends_torn) == (1, [], False)
    assert [r["kind"] for r in again.records] == ["intent", "torn", "result"]


def test_a_complete_last_record_without_newline_is_kept(tmp_path: Path) -> None:
    path = tmp_path / "journal.jsonl"
    path.write_text('{"seq":1,"time":"t","kind":"policy"}', encoding="utf-8")
    contents = read_journal(path)
    assert len(contents.records) == 1 and contents.ends_torn and not contents.tail_torn
    with Journal(path) as journal:
        assert journal.append({"kind": "policy"})["seq"] == 2
    assert [r["seq"] for r in read_journal(path).records] == [1, 2]


@pytest.mark.parametrize(
    ("line", "problem"),
    [
        ("not json", "line 2: not JSON"),
        ("[1, 2]", "line 2: expected a JSON object, got list"),
        ('{"seq": "x", "kind": "policy"}', "line 2: seq: 'x' is not a positive integer"),
        ('{"seq": 5, "kind": 7}', "line 2: kind: 7 is not a string"),
        ('{"seq": 1, "kind": "policy"}', "line 2: seq 1 does not follow seq 1"),
        ("", "line 2: empty line"),
    ],
)
def test_damaged_lines_are_reported_by_number_and_refused_by_a_strict_journal(
    tmp_path: Path, line: str, problem: str
) -> None:
    path = tmp_path / "journal.jsonl"
    path.write_text(
        '{"seq":1,"kind":"policy"}\n' + line + '\n{"seq":3,"kind":"policy"}\n', encoding="utf-8"
    )
    contents = read_journal(path)
    assert [r["seq"] for r in contents.records] == [1, 3]
    assert len(contents.errors) == 1 and contents.errors[0].startswith(problem)
    assert contents.torn_lines == 0
    with pytest.raises(JournalError, match=rf"journal {path}: {problem}"):
        Journal(path)
    with Journal(path, strict=False) as journal:
        assert journal.append({"kind": "policy"})["seq"] == 4


def test_non_utf8_bytes_are_a_damaged_line(tmp_path: Path) -> None:
    path = tmp_path / "journal.jsonl"
    path.write_bytes(b'{"seq":1,"kind":"policy"}\n\xff\xfe\n')
    assert read_journal(path).errors == ["line 2: not UTF-8 text"]


@pytest.mark.parametrize(
    ("record", "message"),
    [
        (["kind"], "record: expected a mapping, got list"),
        ({"kind": "policy", "seq": 9}, "record: field 'seq' is set by append"),
        ({"kind": "policy", "time": "now"}, "record: field 'time' is set by append"),
        ({"sensor": 1}, "record: kind None is not a string"),
        ({"kind": ""}, "record: kind '' is not a string"),
        ({"kind": "result", "device": float("nan")}, "non-finite field.s. device"),
        ({"kind": "result", "device": object()}, "not writable as JSON"),
    ],
)
def test_malformed_records_are_refused_and_nothing_is_written(
    tmp_path: Path, record: Any, message: str
) -> None:
    path = tmp_path / "journal.jsonl"
    with Journal(path) as journal:
        with pytest.raises(JournalError, match=message):
            journal.append(record)
        assert journal.append({"kind": "policy"})["seq"] == 1
    assert len(lines_of(path)) == 1


def test_one_writer_at_a_time(tmp_path: Path) -> None:
    path = tmp_path / "journal.jsonl"
    with Journal(path), pytest.raises(JournalError, match="in use by another process"):
        Journal(path)
    Journal(path).close()  # free again once closed


def test_close_is_safe_twice_and_append_after_close_is_refused(tmp_path: Path) -> None:
    journal = Journal(tmp_path / "journal.jsonl")
    journal.close()
    journal.close()
    assert journal.closed
    with pytest.raises(JournalError, match="closed"):
        journal.append({"kind": "policy"})


def test_unreadable_and_uncreatable_journals_name_the_path(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere" / "journal.jsonl"
    with pytest.raises(JournalError, match=rf"journal {missing}: cannot open for appending"):
        Journal(missing)
    with pytest.raises(JournalError, match=rf"journal {missing}: cannot read"):
        read_journal(missing)


# ------------------------------------------------------------------------ accelgw journal


def write_sample(path: Path) -> None:
    with Journal(path) as journal:
        journal.append(
            {"kind": "intent", "id": 1, "sensor": 1, "label": "S2", "channel": 1, "old": 1.0,
             "new": 1.01, "reason": "operator", "forced": True, "detail": "bench check",
             "caller": {"uid": 1000, "pid": 42, "name": "scale set"}}
        )  # fmt: skip
        journal.append(
            {"kind": "result", "id": 1, "sensor": 1, "label": "S2", "outcome": "stored",
             "device": 1.01, "stored": True, "error": "", "attempts": 1}
        )  # fmt: skip
        journal.append({"kind": "exclude", "sensor": 2, "label": "S3", "caller": None})
        journal.append({"kind": "custom", "note": 1})


def test_cli_prints_one_line_per_record(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "journal.jsonl"
    write_sample(path)
    assert cli.main(["journal", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 4
    assert out[0].split()[:3] == ["1", out[0].split()[1], "intent"]
    assert out[0].endswith(
        "#1 S2: K 1.000000 -> 1.010000 (operator, forced) by uid 1000 pid 42 (scale set): "
        "bench check"
    )
    assert out[1].endswith("#1 S2: stored, device K 1.010000, stored")
    assert out[2].endswith("exclude    S3")
    assert out[3].endswith('custom     {"note": 1}')


def test_cli_tail_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "journal.jsonl"
    write_sample(path)
    assert cli.main(["journal", str(path), "--tail", "2", "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["total"] == 4 and [r["seq"] for r in document["records"]] == [3, 4]
    assert (document["path"], document["torn_lines"], document["errors"]) == (str(path), 0, [])
    assert cli.main(["journal", str(path), "--tail", "99"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 4


def test_cli_reports_torn_and_damaged_lines(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "journal.jsonl"
    write_sample(path)
    with path.open("ab") as handle:
        handle.write(b'{"seq":5,"ki')
    assert cli.main(["journal", str(path)]) == 0
    assert "1 torn line(s)" in capsys.readouterr().err
    damaged = tmp_path / "damaged.jsonl"
    damaged.write_text('{"seq":1,"kind":"policy"}\ngarbage\n', encoding="utf-8")
    assert cli.main(["journal", str(damaged)]) == 1
    captured = capsys.readouterr()
    assert len(captured.out.splitlines()) == 1
    assert captured.err.startswith(f"accelgw journal: error: {damaged}: line 2: not JSON")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["journal", "{missing}"], "accelgw journal: error: journal {missing}: cannot read"),
        (["journal"], "accelgw journal: error: PATH: no journal file given"),
        (["journal", "x", "--tail", "0"], "argument --tail: N: value 0 must be >= 1"),
        (["journal", "x", "--tail", "many"], "argument --tail: N: value 'many' is not an integer"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    missing = str(tmp_path / "missing.jsonl")
    argv = [a.format(missing=missing) for a in argv]
    try:
        code = cli.main(argv)
    except SystemExit as exit_info:  # argparse's own usage errors
        code = exit_info.code  # type: ignore[assignment]
    assert code == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message.format(missing=missing) in err


def test_journal_path_from_args() -> None:
    assert journal_path_from_args(argparse.Namespace(path="a/b.jsonl")) == Path("a/b.jsonl")
    with pytest.raises(UsageError, match="PATH: no journal file given"):
        journal_path_from_args(argparse.Namespace(path=None))


# ------------------------------------------------------------------------ cut anywhere

_record_fields = st.dictionaries(
    st.text(st.characters(codec="utf-8"), min_size=1, max_size=6).filter(
        lambda k: k not in ("seq", "time", "kind")
    ),
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(2**40), 2**40),
        st.floats(allow_nan=False, allow_infinity=False),
        st.text(st.characters(codec="utf-8"), max_size=12),
    ),
    max_size=4,
)


@settings(max_examples=40, derandomize=True, deadline=None)
@given(st.lists(_record_fields, min_size=1, max_size=6), st.floats(0.0, 1.0))
def test_a_journal_cut_at_any_byte_still_parses_and_takes_appends(
    tmp_path_factory: pytest.TempPathFactory, fields: list[dict[str, Any]], where: float
) -> None:
    """A power cut may keep any prefix of the last appends: the journal must parse anyway."""
    path = tmp_path_factory.mktemp("cut") / "journal.jsonl"
    with Journal(path) as journal:
        written = [journal.append({"kind": "note", **f}) for f in fields]
    data = path.read_bytes()
    cut = int(where * len(data))
    path.write_bytes(data[:cut])
    contents = read_journal(path)
    complete = data[:cut].count(b"\n")
    assert contents.errors == []
    assert contents.records[:complete] == written[:complete]
    assert len(contents.records) in (complete, complete + 1)  # a cut right before a newline
    assert contents.torn_lines == (1 if contents.tail_torn else 0)
    with Journal(path) as journal:
        last = journal.append({"kind": "note"})
    again = read_journal(path)
    assert again.errors == [] and again.records[-1] == last
    assert again.torn_lines == contents.torn_lines
    assert [r["seq"] for r in again.records] == sorted({r["seq"] for r in again.records})
