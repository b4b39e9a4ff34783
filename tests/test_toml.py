"""The one TOML writer (`devices.io.toml`): whatever it writes, `tomllib` reads back unchanged."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from app.config import ExperimentConfig, config_to_toml
from devices.io.toml import to_toml

NASTY = [
    "plain",
    "two\nlines",
    "cr\rlf\r\n",
    'a "quoted" word',
    "back\\slash\\",
    "tab\there",
    "bell\x07 nul\x00 del\x7f esc\x1b",
    '\'single\' and """triple"""',
    "unicode: µm, Ø, 指",
    "",
]


@pytest.mark.parametrize("text", NASTY)
def test_every_string_and_key_reads_back(text: str) -> None:
    tables = {"session": {"identity": text, text or "empty": 1, "decoder": {"note": text, "items": [text]}}}
    assert tomllib.loads(to_toml(tables)) == tables


def test_random_text_reads_back() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        text = "".join(chr(c) for c in rng.integers(0, 0x250, 30) if not 0xD800 <= c < 0xE000)
        assert tomllib.loads(to_toml({"t": {"s": text, "k": {text: text}}})) == {
            "t": {"s": text, "k": {text: text}}
        }


def test_numbers_nested_tables_and_none() -> None:
    tables = {
        "session": {
            "rows": np.int64(7),
            "ok": np.bool_(True),
            "t": 0.1 + 0.2,
            "big": 1e300,
            "inf": -math.inf,
            "skipped": None,
            "items": (2, 7),
            "decoder": {"stations": np.array([1, 2]), "deeper": {"x": 1}},
        }
    }
    back = tomllib.loads(to_toml(tables))["session"]
    assert back["rows"] == 7 and back["ok"] is True and back["t"] == 0.1 + 0.2 and back["big"] == 1e300
    assert back["inf"] == -math.inf and "skipped" not in back and back["items"] == [2, 7]
    assert back["decoder"] == {"stations": [1, 2], "deeper": {"x": 1}}
    assert math.isnan(tomllib.loads(to_toml({"a": {"n": math.nan}}))["a"]["n"])


def test_unsupported_values_are_refused_by_name() -> None:
    with pytest.raises(TypeError, match=r"cannot write .*object.* as TOML"):
        to_toml({"a": {"x": object()}})


def test_the_config_goes_through_the_same_writer() -> None:
    cfg = ExperimentConfig().replace(contact="sync", reference_station=5)
    text = config_to_toml(cfg)
    assert text == to_toml({"config": cfg.to_dict()})
    assert tomllib.loads(text)["config"]["fingers"] == {"1": "thumb", "2": "index", "3": "middle"}
