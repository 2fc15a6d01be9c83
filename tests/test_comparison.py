"""The paper's figures beside ours: each read from the loop, scenario and statistic it names."""

import numpy as np
import pytest

from aobook import studies
from aobook.comparison import PaperValue, paper_comparison


def _loop(mean, sigma=0.0):
    return {"mean_nm": mean, "sigma_nm": sigma}


def test_each_value_is_read_from_its_scenarios_loop():
    multi = studies.STUDIES["multi-layer"]
    record = {"scenarios": {s.name: {"loops": {"zero-delay": _loop(100.0 + i), "delayed": _loop(110.0 + i),
                                               "mag10": _loop(105.0 + i)}} for i, s in enumerate(multi.scenarios)}}
    rows = {r["quantity"]: r for r in paper_comparison(multi, record)}
    assert list(rows) == [v.quantity for v in multi.paper]
    assert rows["zero-delay"]["ours"] == 100.0 and rows["delayed"]["ours"] == 110.0    # the single layer's loops
    assert rows["35 layers"]["ours"] == 107.0 and rows["35 layers"]["paper"] == 166.4
    assert {r["kind"] for r in rows.values()} == {"absolute"}


def test_statistics_run_over_the_noisy_magnitudes_up_to_ten_and_name_what_is_missing():
    snr = studies.STUDIES["guide-star-snr"]
    record = {"scenarios": {s.name: {"loops": {"zero-delay": _loop(140.0 + i), "delayed": _loop(0.0, 70.0 + i),
                                               "mag10": _loop(0.0, 10.0 * i)}}
                            for i, s in enumerate(snr.scenarios)}}
    rows = {r["quantity"]: r for r in paper_comparison(snr, record)}
    # magnitudes 5-10 are the first six conditions: sigma_BW 70-75, sigma_pred 0-50
    assert rows["sigma_bw mean"]["ours"] == 72.5 and rows["mag10 sigma_pred max"]["ours"] == 50.0
    assert rows["mag10 sigma_pred min"]["ours"] == 0.0
    assert rows["sigma_bw std"]["ours"] == pytest.approx(np.std(np.arange(70.0, 76.0), ddof=1))
    assert rows["zero-delay at magnitude 6"]["ours"] == 141.0 and rows["sigma_bw std"]["kind"] == "sigma_bw std"
    del record["scenarios"]["magnitude 10"]
    with pytest.raises(ValueError, match="'magnitude 10'"):
        paper_comparison(snr, record)
    partial = {r["quantity"]: r["ours"] for r in paper_comparison(snr, record, missing="none")}
    assert partial["zero-delay at magnitude 10"] is None and partial["mag10 sigma_pred max"] is None
    assert partial["zero-delay at magnitude 6"] == 141.0          # what the record holds is still read
    with pytest.raises(ValueError, match="missing = 'skip'"):
        paper_comparison(snr, record, missing="skip")


def test_a_value_of_an_unknown_statistic_or_kind_is_refused():
    with pytest.raises(ValueError, match="statistic"):
        PaperValue("x", 1.0, "mag10", statistic="median")
    with pytest.raises(ValueError, match="kind"):
        PaperValue("x", 1.0, "mag10", kind="other")
