"""docs/messages.md holds the signal reference generated from the DBC, current."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dbc import Codec
from dbc.doc import BEGIN, END, main, render, replace_section

ROOT = Path(__file__).parents[2]
PAGE = ROOT / "docs" / "messages.md"


def test_the_signal_reference_is_the_dbcs() -> None:
    page = PAGE.read_text(encoding="utf-8")
    assert replace_section(page, render(Codec())) == page, (
        "docs/messages.md is stale: run python -m dbc.doc --write docs/messages.md"
    )
    assert main(["--check", str(PAGE)]) == 0


def test_every_message_and_signal_is_in_the_reference() -> None:
    text = render(Codec())
    for message in Codec().database.messages:
        assert f"### 0x{message.frame_id:03X} {message.name}" in text
        for sig in message.signals:
            assert f"| {sig.name} | {sig.start}\\|{sig.length} |" in text


def test_check_write_and_print(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    stale = tmp_path / "page.md"
    stale.write_text(f"intro\n\n{BEGIN}\nold\n{END}\n\nrest\n", encoding="utf-8")
    assert main(["--check", str(stale)]) == 1
    assert "stale" not in capsys.readouterr().out
    assert main(["--write", str(stale)]) == 0
    written = stale.read_text(encoding="utf-8")
    assert written.startswith("intro\n\n" + BEGIN) and written.endswith(END + "\n\nrest\n")
    assert main(["--check", str(stale)]) == 0
    (tmp_path / "bare.md").write_text("no markers\n", encoding="utf-8")
    assert main(["--check", str(tmp_path / "bare.md")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no '<!-- BEGIN" in err
    assert main(["--check", str(tmp_path / "missing.md")]) == 2
    done = subprocess.run(
        [sys.executable, "-m", "dbc.doc"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert done.stdout == render(Codec())
