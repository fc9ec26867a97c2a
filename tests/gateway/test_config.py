"""The daemon's configuration file: defaults, the example, every problem at once."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway import cli
from gateway.config import (
    MAX_CONFIG_BYTES,
    SECTIONS,
    ConfigError,
    GatewayConfig,
    example_config,
    load_config,
    parse_config,
)


def test_the_example_is_complete_and_parses_to_the_defaults() -> None:
    text = example_config()
    document = tomllib.loads(text)
    assert set(document) == set(SECTIONS)
    for name, cls in SECTIONS.items():
        assert set(document[name]) == {f.name for f in dataclasses.fields(cls)}
    parsed = parse_config(document)
    assert dataclasses.replace(parsed, path="") == GatewayConfig()
    # every key carries a one-line description in the file
    assert text.count("\n# ") >= sum(len(dataclasses.fields(c)) for c in SECTIONS.values())


def test_an_empty_file_is_every_default(tmp_path: Path) -> None:
    path = tmp_path / "empty.toml"
    path.write_text("")
    assert dataclasses.replace(load_config(path), path="") == GatewayConfig()


def test_every_problem_is_reported_at_once_with_key_value_and_limit() -> None:
    document = {
        "source": {"sync_rate_hz": 5000, "node_ids": [1, 2], "frobnicate": 1},
        "writeback": {"policy": "sometimes", "max_relative_change": "2%"},
        "control": {"mode": "rwx"},
        "bogus": {},
    }
    with pytest.raises(ConfigError) as caught:
        parse_config(document, "f.toml")
    problems = caught.value.problems
    assert len(problems) == 7
    text = "\n".join(problems)
    assert "source.sync_rate_hz: value 5000 outside [1, 1000]" in text
    assert "source.frobnicate: unknown key" in text
    assert "writeback.policy: value 'sometimes' is not one of auto, manual, off" in text
    assert "writeback.max_relative_change: value '2%' is not a number" in text
    assert "[bogus]: unknown table" in text
    assert all(p.startswith("f.toml: ") and "\n" not in p for p in problems)


def test_cross_checks() -> None:
    with pytest.raises(ConfigError, match=r"ready_nodes: value 9 above the 4 nodes"):
        parse_config({"source": {"node_ids": [1, 2, 3, 4]}})
    with pytest.raises(ConfigError, match="repeats a node id"):
        parse_config({"source": {"node_ids": [1, 1, 2, 3]}})


def test_bool_is_not_a_number_and_ints_become_floats() -> None:
    with pytest.raises(ConfigError, match="sync_rate_hz: value True is not a number"):
        parse_config({"source": {"sync_rate_hz": True}})
    c = parse_config({"source": {"sync_rate_hz": 100}})
    assert isinstance(c.source.sync_rate_hz, float)


def test_unreadable_oversize_binary_and_bad_toml_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.toml")
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (MAX_CONFIG_BYTES + 1))
    with pytest.raises(ConfigError, match="larger than"):
        load_config(big)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(binary)
    broken = tmp_path / "broken.toml"
    broken.write_text("[source\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(broken)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path)


def test_replace_validates_like_a_file() -> None:
    c = GatewayConfig().replace(writeback={"policy": "manual"})
    assert c.writeback.policy == "manual"
    with pytest.raises(ConfigError):
        GatewayConfig().replace(writeback={"policy": "never"})
    assert (
        GatewayConfig()
        .replace(fdir={"confirm_samples": 7})
        .changed_outside_reloadable(GatewayConfig())
        == []
    )
    changed = GatewayConfig().replace(source={"channel": "can1"})
    assert changed.changed_outside_reloadable(GatewayConfig()) == ["source.channel"]


toml_values = st.recursive(
    st.none().map(lambda _: 0)
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True)
    | st.text(max_size=20),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=6,
)


# generation is slow on a busy machine; the health check would fail the test for that alone
@pytest.mark.slow
@settings(suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(
    st.dictionaries(
        st.sampled_from([*SECTIONS, "other"]),
        st.dictionaries(
            st.sampled_from(
                [*sorted({f.name for c in SECTIONS.values() for f in dataclasses.fields(c)}), "x"]
            ),
            toml_values,
            max_size=6,
        )
        | toml_values,
        max_size=4,
    )
)
def test_any_document_is_accepted_or_refused_with_config_error(document: dict[str, object]) -> None:
    try:
        parse_config(document)
    except ConfigError as error:
        assert error.problems and all(isinstance(p, str) and "\n" not in p for p in error.problems)


def test_cli_config_example_and_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["config", "example"]) == 0
    example = capsys.readouterr().out
    good = tmp_path / "good.toml"
    good.write_text(example)
    assert cli.main(["config", "check", str(good)]) == 0
    assert "valid" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text('[source]\nsync_rate_hz = 0\nkind = "usb"\n')
    assert cli.main(["config", "check", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2
    assert all("Traceback" not in line for line in err)


def test_the_configuration_page_shows_the_current_example() -> None:
    page = (Path(__file__).parents[2] / "docs" / "configuration.md").read_text(encoding="utf-8")
    assert example_config() in page


def test_to_toml_reads_back_equal(tmp_path: Path) -> None:
    config = GatewayConfig().replace(
        source={"channel": 'can "1"', "node_ids": [9, 8, 7, 6, 5, 4, 3, 2, 1]},
        fdir={"noise_sigma": 1.25e-4},
    )
    path = tmp_path / "c.toml"
    path.write_text(config.to_toml())
    assert dataclasses.replace(load_config(path), path="") == dataclasses.replace(config, path="")
