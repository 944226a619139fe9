"""`dany bench --quick --json` writes a well-formed file (no assertions on times)."""

import json

from dany.live.cli import main


def test_quick_json_is_well_formed(tmp_path, tiny_model_path):
    out = tmp_path / "bench.json"
    plot = tmp_path / "bench.png"
    args = ["bench", "--quick", "--units", "2", "--no-e2e", "--checkpoint", str(tiny_model_path)]
    assert main([*args, "--json", str(out), "--plot", str(plot)]) == 0
    data = json.loads(out.read_text())
    assert data["environment"]["threads"] == 1 and data["environment"]["device"] == "cpu"
    steps = {(r["steps"], r["guidance"]) for r in data["compute"]}
    assert steps == {(s, g) for s in (1, 4, 10) for g in ("batched", "none")}
    for row in data["compute"]:
        assert row["units"] == 2 and row["median_ms"] > 0 and row["p99_ms"] >= row["median_ms"]
        assert row["budget_share"] == row["median_ms"] / row["unit_ms"]
    assert data["paper_configuration"]["window_frames"] == 256
    assert data["offline"]["realtime_factor"] > 0
    assert data["end_to_end"] is None
    assert plot.stat().st_size > 1000
