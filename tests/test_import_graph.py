"""The package import graph has no cycle and keeps its rules (library never imports a service;
services share only services.common and services.pairing)."""

from pathlib import Path

from ohsn_common.import_graph import cycles, report, violations

ROOT = Path(__file__).resolve().parents[1]


def test_the_packages_import_no_loop_and_break_no_rule():
    text, clean = report(ROOT)
    assert clean, text


def test_a_loop_and_an_upward_import_are_caught():
    edges = {"ohsn_common.sim": {"ohsn_common.mpc"}, "ohsn_common.mpc": {"ohsn_common.sim"}}
    assert cycles(edges)
    assert violations({"ohsn_common.bench": {"services.mpc"}})
    assert violations({"services.mpc": {"services.sim_source"}})
    assert not violations({"services.mpc": {"services.pairing", "ohsn_common.sim"}})
