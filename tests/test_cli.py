"""The command line: results.json shape, figures, clear errors instead of tracebacks."""

import json
import subprocess
import sys

from ohsn_common.cli import main


def test_bench_writes_results_and_table(tmp_path, capsys):
    rc = main(
        [
            "bench",
            "--methods",
            "orca,sf",
            "--scenarios",
            "low,high",
            "--episodes",
            "6",
            "--workers",
            "2",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    res = json.loads((tmp_path / "results.json").read_text())
    rows = res["results"]
    assert [(r["method"], r["scenario"]) for r in rows] == [
        ("orca", "low"),
        ("orca", "high"),
        ("sf", "low"),
        ("sf", "high"),
    ]
    for r in rows:
        assert r["episodes"] == 6 and r["seed"] == 0
        assert abs(r["sr"] + r["cr"] + r["or"] - 1) < 1e-9
        for key in ("ant_s", "atl_m", "air", "sr_ci95", "min_separation_m", "frozen"):
            assert key in r
    assert (tmp_path / "success_rates.png").stat().st_size > 1000
    assert "| orca | low | 6 |" in capsys.readouterr().out
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 24


def test_bench_is_reproducible_across_worker_counts(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    main(
        [
            "bench",
            "--methods",
            "orca",
            "--scenarios",
            "mid",
            "--episodes",
            "4",
            "--workers",
            "1",
            "--out",
            str(a),
        ]
    )
    main(
        [
            "bench",
            "--methods",
            "orca",
            "--scenarios",
            "mid",
            "--episodes",
            "4",
            "--workers",
            "2",
            "--out",
            str(b),
        ]
    )
    ea = [json.loads(x) for x in (a / "episodes.jsonl").read_text().splitlines()]
    eb = [json.loads(x) for x in (b / "episodes.jsonl").read_text().splitlines()]
    for x, y in zip(ea, eb, strict=False):
        assert (x["outcome"], x["steps"], x["path_length_m"]) == (
            y["outcome"],
            y["steps"],
            y["path_length_m"],
        )


def test_render_writes_png(tmp_path):
    out = tmp_path / "ep.png"
    assert (
        main(
            ["render", "--method", "orca", "--scenario", "mid", "--episode", "1", "--out", str(out)]
        )
        == 0
    )
    assert out.stat().st_size > 5000


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "ohsn_common.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_user_mistakes_get_one_line_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[humans]\ncooperative = -3\n")
    for args, needle in [
        (["bench", "--methods", "nope", "--episodes", "1"], "unknown method 'nope'"),
        (["bench", "--scenarios", "medium", "--episodes", "1"], "unknown scenario 'medium'"),
        (["bench", "--scenarios", str(bad), "--episodes", "1"], "humans"),
        (["bench", "--episodes", "0"], "positive integer"),
        # found when the names are read, not after every shorter horizon has run
        (
            ["sweep-horizon", "--scenarios", "low", "--h-max", "11", "--episodes", "50"],
            "mpc-h11: horizon 11 outside 1..10",
        ),
    ]:
        p = run_cli(*args)
        assert p.returncode == 2, p.stderr
        assert needle in p.stderr
        assert "Traceback" not in p.stderr
