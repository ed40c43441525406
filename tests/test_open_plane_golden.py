"""The open plane must not change by one bit (issue 21): episodes recorded before worlds with
walls existed, replayed now, field for field (timing aside; new fields may be added)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ohsn_common.bench import methods
from ohsn_common.interfaces.episode import run_episode
from ohsn_common.sim.scenarios import BUILTIN, make_episode

GOLDEN = json.loads((Path(__file__).parent / "golden" / "open_plane_golden.json").read_text())


@pytest.mark.parametrize("method", ["orca", "sf", "stay"])
def test_open_plane_episodes_are_bit_identical(method):
    for want in (r for r in GOLDEN["records"] if r["method"] == method):
        sc = BUILTIN[want["scenario"]]
        got = run_episode(methods.build(method, sc), make_episode(sc, want["seed"], want["index"]))
        have = got.to_dict()
        assert {k: have[k] for k in want} == want
