"""The shipped model cards are what their trainers write from the shipped records."""

import json
from pathlib import Path

import pytest

from ohsn_common.baselines.learned.train import write_model_card as learned_card
from ohsn_common.coop.train import write_model_card as coop_card
from ohsn_common.horizon.train import write_model_card as horizon_card
from ohsn_common.predict.train import write_model_card as predict_card

WEIGHTS = Path(__file__).resolve().parents[1] / "ohsn_common" / "weights"


@pytest.mark.parametrize(
    ("name", "write"),
    [
        ("coop_transformer", coop_card),
        ("trajectory_predictor", predict_card),
        ("horizon_policy", horizon_card),
        ("gstrl_policy", learned_card),
        ("dsrnn_policy", learned_card),
    ],
)
def test_a_shipped_card_is_its_record_written_out(tmp_path, name, write):
    out = tmp_path / f"{name}.md"
    write(out, json.loads((WEIGHTS / f"{name}.json").read_text()))
    assert out.read_text() == (WEIGHTS / f"{name}.md").read_text()
