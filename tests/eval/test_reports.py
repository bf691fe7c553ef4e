import json

import numpy as np
from PIL import Image

from spnav_jax.eval import metrics as M
from spnav_jax.eval import reports as R


def _results():
    eps = {
        "SpNav": [
            M.EpisodeMetrics("a", "SpON", 0.4, 3.0, 0.8, True, True, 2.4, 12),
            M.EpisodeMetrics("b", "SpAN", 1.6, 5.0, 0.0, False, True, 3.0, 20),
        ],
        "Random": [M.EpisodeMetrics("a", "SpON", 4.0, 2.0, 0.0, False, False, 2.4, 150)],
    }
    return {k: M.aggregate_by_task(v) for k, v in eps.items()}, eps


def test_table1_shape_and_numbers():
    res, _ = _results()
    md = R.table1_markdown(res)
    lines = [ln for ln in md.splitlines() if ln.startswith("|")]
    assert len(lines) == 2 + 2
    assert lines[0].count("|") == 14 + 1  # Method, 12 metrics, N
    spnav = lines[2].split("|")[1:-1]
    assert spnav[0].strip() == "SpNav"
    # SpON: NE 0.40, PL 3.00, SPL 80.0, SR 100.0%; Average SR = (100 + 0) / 2.
    assert [c.strip() for c in spnav[1:5]] == ["0.40", "3.00", "80.0", "100.0%"]
    assert spnav[12].strip() == "50.0%"
    rnd = lines[3].split("|")[1:-1]
    assert rnd[5].strip() == "–"  # no SpAN episodes


def test_table2_and_table4_use_average():
    res, _ = _results()
    for md in (R.table2_markdown(res), R.table4_markdown(res)):
        row = [ln for ln in md.splitlines() if ln.startswith("| SpNav")][0].split("|")[1:-1]
        assert [c.strip() for c in row[1:6]] == ["1.00", "4.00", "40.0", "50.0%", "2"]


def test_json_is_strict_and_complete(tmp_path):
    res, eps = _results()
    doc = R.results_json(res, eps, meta={"seed": 0})
    p = R.write_json(tmp_path / "r.json", doc)
    back = json.loads(p.read_text())
    assert back["results"]["Random"]["SpAN"]["ne"] is None
    assert back["results"]["SpNav"]["Average"]["sr"] == 0.5
    assert len(back["episodes"]["SpNav"]) == 2 and back["meta"]["seed"] == 0


def test_bar_plot_writes_png(tmp_path):
    res, _ = _results()
    p = R.bar_plot(res, tmp_path / "bars.png")
    img = np.asarray(Image.open(p))
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    assert img.std() > 0
