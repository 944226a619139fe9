"""`dany bench --quick --json` writes a well-formed file (no assertions on times), bad counts are refused."""

import json

import numpy as np
import pytest

from dany.live.cli import main


def test_quick_json_is_well_formed(tmp_path, tiny_model_path, capsys):
    out = tmp_path / "bench.json"
    plot = tmp_path / "bench.png"
    args = ["bench", "--quick", "--units", "2", "--no-e2e", "--checkpoint", str(tiny_model_path)]
    assert main([*args, "--json", str(out), "--plot", str(plot)]) == 0
    data = json.loads(out.read_text())
    assert data["environment"]["threads"] == 1 and data["environment"]["device"] == "cpu"
    steps = {(r["steps"], r["guidance"]) for r in data["compute"]}
    assert steps == {(s, g) for s in (1, 4, 10) for g in ("one-pass", "batched", "none")}  # a distilled model
    table = capsys.readouterr().out
    for row in data["compute"]:
        assert row["units"] == 2 and row["median_ms"] > 0 and row["p99_ms"] >= row["median_ms"]
        # the budget is one unit of the model: 8 frames at 30 fps; the figures are the samples'
        assert row["unit_ms"] == pytest.approx(1000 * 8 / 30)
        assert len(row["samples_ms"]) == 2 and row["median_ms"] == pytest.approx(np.median(row["samples_ms"]))
        assert f"| default | {row['steps']} | {row['guidance']} | 2 | {row['median_ms']:.1f} |" in table
    # --quick times the paper configuration on one unit; 50 steps of a paper-size model are slower
    assert data["paper_configuration"]["units"] == 1
    assert data["paper_configuration"]["speedup_of_default_live"] > 1
    assert data["offline"]["realtime_factor"] > 0
    assert data["offline"]["batch"] == 8 and data["offline"]["batch_realtime_factor"] > 0
    # a troupe of 1 and of 4 partners, each one batched pass per unit
    assert [r["partners"] for r in data["troupe"]] == [1, 4]
    for row in data["troupe"]:
        assert row["units"] == 2 and 0 < row["median_ms"] <= row["p99_ms"]
    # one partner with music, 1 and 4 drafts of each own unit
    assert [r["candidates"] for r in data["drafts"]] == [1, 4]
    assert all(0 < r["median_ms"] <= r["p99_ms"] for r in data["drafts"])
    assert data["end_to_end"] is None
    assert plot.stat().st_size > 1000
    assert main(["bench", "--tables", str(out)]) == 0  # the README's tables, from the file alone
    tables = capsys.readouterr().out
    assert "| 4 (live default) |" in tables and "| partners | units |" in tables
    assert "| drafts per own unit |" in tables
    assert f"{data['offline']['batch_realtime_factor']:.1f}x" in tables


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--units", "0"], "--units must be at least 1, got 0"),
        (["--threads", "0"], "--threads must be at least 1, got 0"),
        (["--json", "/nonexistent/dir/b.json"], "folder /nonexistent does not exist"),
        (["--device", "tpu"], "unknown device 'tpu'"),
    ],
)
def test_bad_options_are_one_line_errors_before_any_timing(capsys, extra, needle):
    assert main(["bench", "--quick", "--no-e2e", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("dany bench: error:") and needle in err


def test_compared_configurations_are_timed_in_turns():
    """A table's rows share the machine's moods: their units are timed in alternating turns, the
    warm-up whole on the first turn only."""
    from dany.engine.runtime.bench import _in_turns

    calls = []

    def measure(name):
        def run(units, seconds, *, first, at_least):
            calls.append((name, units, first))
            return [float(len(calls))] * units

        return run

    times = _in_turns([measure("a"), measure("b")], units=11, max_seconds=30.0, rounds=5)
    assert [c[0] for c in calls] == ["a", "b"] * 5
    assert [len(t) for t in times] == [11, 11] and [c[1] for c in calls[::2]] == [3, 2, 2, 2, 2]
    assert [c[2] for c in calls] == [True, True] + [False] * 8
    assert max(times[0]) > min(times[1])  # a's last turn came after b's first
