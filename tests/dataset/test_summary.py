"""A run's figures over several runs (what the demos print): the first-shot yield and the true error, per run and as
median and worst."""

from types import SimpleNamespace

from imgpipe.dataset.summary import distribution, run_summary


def _rec(region, file, status, mean=None, p95=None):
    return SimpleNamespace(region=region, file=file, status=SimpleNamespace(value=status), true_err_mean_px=mean,
                           true_err_p95_px=p95)


def test_first_shot_yield_counts_only_regions_ok_on_their_first_attempt():
    recs = [
        _rec(1, "capture/part_1/r/region_01.jpg", "ok", 0.1, 0.2),
        _rec(2, "capture/part_1/r/region_02.jpg", "skipped", 0.9, 2.0),  # superseded by its re-shoot
        _rec(2, "capture/part_1/r/region_02_a2.jpg", "ok", 0.3, 0.5),
        _rec(3, "capture/part_1/r/region_03.jpg", "flagged", 0.2, 0.4),
        _rec(4, "capture/part_1/r/region_04.jpg", "quarantined", 1.5, 3.0),
    ]
    s = run_summary(recs)
    assert s["regions"] == 4 and s["first_shot_yield"] == 0.25
    assert s["counts"] == {"ok": 2, "skipped": 1, "flagged": 1, "quarantined": 1}
    # The superseded shot's error is not the region's: the re-shoot's is.
    assert s["true_error_px"]["p95_worst"] == 3.0 and s["true_error_px"]["regions"] == 4
    assert s["true_error_px"]["mean"] == round((0.1 + 0.3 + 0.2 + 1.5) / 4, 3)


def test_distribution_reports_median_and_worst_in_the_bad_direction():
    runs = [{"first_shot_yield": y, "true_error_px": {"mean": m, "p95_worst": w}}
            for y, m, w in ((1.0, 0.1, 0.5), (0.5, 0.3, 1.2), (0.75, 0.2, 0.8))]
    d = distribution(runs)
    assert d["runs"] == 3
    assert d["first_shot_yield"] == {"median": 0.75, "worst": 0.5}  # worst yield is the lowest
    assert d["true_error_mean_px"] == {"median": 0.2, "worst": 0.3}
    assert d["true_error_p95_worst_px"] == {"median": 0.8, "worst": 1.2}


def test_the_gates_confusion_table_counts_each_measured_shot_by_its_true_p95():
    recs = [
        _rec(1, "r/region_01.jpg", "ok", 0.2, 0.6),
        _rec(2, "r/region_02.jpg", "quarantined", 0.4, 1.0),  # at the 1 px edge: the lower class
        _rec(3, "r/region_03.jpg", "flagged", 0.5, 1.2),
        _rec(4, "r/region_04.jpg", "ok", 0.9, 2.4),  # let through
        _rec(5, "r/region_05.jpg", "quarantined", 1.5, 3.0),
        _rec(6, "r/region_06.jpg", "quarantined"),  # SIFT refused it: no true error, not counted
        _rec(7, "r/region_07.jpg", "skipped", 0.3, 0.5),  # superseded: no verdict of its own
    ]
    s = run_summary(recs)
    assert s["gates"] == {"p95<=1": {"passed": 1, "refused": 1}, "1<p95<=1.5": {"passed": 1, "refused": 0},
                          "p95>1.5": {"passed": 1, "refused": 1}}
    d = distribution([s, s, {**s, "gates": {"p95>1.5": {"passed": 0, "refused": 4}}}])
    assert d["gates"] == {"p95<=1": {"passed": 2, "refused": 2}, "1<p95<=1.5": {"passed": 2, "refused": 0},
                          "p95>1.5": {"passed": 2, "refused": 6}}


def _value_column(dist, *, with_label: bool = False) -> str:
    """The demo table's distribution rows as a person reads them at 80 columns: the value column (with its label
    column when ``with_label``), its wrapped lines joined (and no line wider than 80)."""
    from rich.console import Console
    from rich.table import Table

    from imgpipe.cli.capture import _distribution_rows

    t = Table(show_header=False)
    t.add_column("what")
    t.add_column("value", overflow="fold")
    _distribution_rows(t, dist)
    con = Console(width=80, record=True, color_system=None)
    con.print(t)
    out = con.export_text()
    assert max(len(line) for line in out.splitlines()) <= 80
    rows = [line for line in out.splitlines() if line.count("│") == 3]
    return " ".join(" ".join((line.replace("│", " ") if with_label else line.split("│")[2]).split()) for line in rows)


def test_the_demo_table_shows_the_gates_confusion_at_80_columns():
    recs = [_rec(1, "r/region_01.jpg", "ok", 0.2, 0.6), _rec(2, "r/region_02.jpg", "ok", 0.9, 2.4),
            _rec(3, "r/region_03.jpg", "quarantined", 1.5, 3.0)]
    text = _value_column(distribution([run_summary(recs)] * 2))
    assert "true p95<=1 px 2 / 0" in text and "true p95>1.5 px 2 / 2" in text and "1<p95<=1.5 px 0 / 0" in text


def test_the_demo_table_shows_the_detectors_figures_over_the_runs_at_80_columns():
    recs = [_rec(1, "r/region_01.jpg", "ok", 0.2, 0.6)]
    runs = [{**run_summary(recs), "inspection": {"image_auroc": None, "pixel_auroc": pa, "aupro_30": ap, "detection_rate": dr,
                                                 "false_alarms_per_image": fa}}
            for pa, ap, dr, fa in ((0.9, 0.8, 0.5, 0.0), (0.8, 0.7, 0.25, 0.5), (0.85, 0.75, 0.75, 0.25))]
    text = _value_column(distribution(runs))
    # median and worst, each in its bad direction; an undefined figure is a dash
    assert "image AUROC -" in text and "pixel AUROC 0.850 / 0.800" in text and "AUPRO 0.750 / 0.700" in text
    assert "found 50% / 25%" in text and "false alarms/image 0.250 / 0.500" in text


def test_the_measured_usable_coverage_over_the_runs_is_its_median_and_lowest_at_80_columns():
    recs = [_rec(1, "r/region_01.jpg", "ok", 0.2, 0.6)]
    runs = [{**run_summary(recs), "usable_coverage": u} for u in (0.95, 0.991, 0.97, None)]  # None: a real run
    d = distribution(runs)
    assert d["usable_coverage"] == {"median": 0.97, "worst": 0.95}
    assert "usable coverage, runs measured median 97.0%, worst 95.0%" in " ".join(
        [_value_column_with_label(d)])
    assert "usable_coverage" not in distribution([run_summary(recs)] * 2)  # not measured: no figure


def _value_column_with_label(dist) -> str:
    """The demo table's distribution rows at 80 columns, label and value of each row joined."""
    return _value_column(dist, with_label=True)


def test_status_counts_are_the_shots_per_status_and_the_true_error_per_region():
    from imgpipe.dataset.summary import status_counts

    recs = [_rec(1, "r/region_01.jpg", "ok", 0.2, 0.6), _rec(2, "r/region_02.jpg", "quarantined"),
            _rec(2, "r/region_02_a2.jpg", "ok", 0.3, 0.7)]
    assert status_counts(recs) == ({"ok": 2, "quarantined": 1}, {1: (0.2, 0.6), 2: (0.3, 0.7)})
