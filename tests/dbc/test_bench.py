"""The codec micro-benchmark runs and reports every message (it never fails on timings)."""

from __future__ import annotations

import pytest

from dbc import Codec
from dbc.bench import main, typical_values


def test_bench_reports_every_message(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--repeat", "10"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines[1:]] == list(Codec().names)


def test_typical_values_encode_and_decode_to_themselves() -> None:
    codec = Codec()
    for name in codec.names:
        values = typical_values(codec, name)
        frame = codec.encode(name, values)
        decoded = codec.decode(codec.message(name).frame_id, frame, names=False)
        assert {signal: decoded[signal] for signal in values} == values, name


def test_bad_repeat_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["--repeat", "1"])
    assert stop.value.code == 2
    assert "--repeat: 1 outside [10, 1000000]" in capsys.readouterr().err
