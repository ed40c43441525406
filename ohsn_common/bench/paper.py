"""The published Table I of the paper, for reference beside our measured rows (rates in %)."""

from __future__ import annotations

# method -> scenario -> (SR, CR, OR, ANT s, AIR %)
PUBLISHED_TABLE_I: dict[str, dict[str, tuple[float, float, float, float, float]]] = {
    "ORCA": {"low": (66.4, 24.4, 9.2, 12.18, 28.19), "mid": (75.6, 15.2, 9.2, 12.66, 25.75),
             "high": (84.8, 7.2, 8.0, 12.21, 24.24)},
    "SF": {"low": (18.0, 72.4, 9.6, 14.69, 26.80), "mid": (30.4, 56.4, 13.2, 14.16, 24.23),
           "high": (42.0, 45.2, 12.8, 14.64, 22.51)},
    "DS-RNN": {"low": (51.2, 42.4, 6.4, 12.60, 21.54), "mid": (56.4, 36.8, 6.8, 13.06, 20.97),
               "high": (70.0, 21.2, 8.8, 12.42, 18.79)},
    "GST-RL": {"low": (82.8, 10.0, 7.2, 13.78, 12.54), "mid": (84.8, 7.2, 8.0, 13.30, 12.09),
               "high": (89.6, 5.6, 4.8, 12.42, 11.51)},
    "Ours": {"low": (87.6, 11.6, 0.8, 10.99, 25.84), "mid": (92.0, 7.2, 0.8, 10.33, 23.25),
             "high": (96.4, 2.8, 0.8, 9.88, 20.40)},
}  # fmt: skip
OURS_TO_PAPER = {"orca": "ORCA", "sf": "SF", "dsrnn": "DS-RNN", "gstrl": "GST-RL", "ours": "Ours"}
