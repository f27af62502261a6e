"""The comparison report: its conclusion follows from the numbers, its HTML opens offline
in a real browser with every figure loaded."""

from __future__ import annotations

import base64
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from ehas import report
from ehas.limits import check_limits
from ehas.models.params import DEFAULT_PRESET, load_preset

PARAMS = load_preset(DEFAULT_PRESET)


def _metrics(heave: float, pitch: float, roll: float, **extra: float) -> dict:
    m = {"peak_heave_acc": heave, "peak_pitch_acc": pitch, "peak_roll_acc": roll,
         "rms_heave_acc": heave / 3, "rms_pitch_acc": pitch / 3, "rms_roll_acc": roll / 3,
         "max_stroke": 0.03, "max_tyre_unload_ratio": 0.5, "rms_tyre_load_ratio": 0.2,
         "max_actuator_force": 1000.0, "min_pressure_margin": 5e6, "clip_count": 0}
    m.update(extra)
    return m


def _study() -> dict:
    runs = {"passive": _metrics(2.0, 2.0, 2.0, max_actuator_force=0.0,
                                min_pressure_margin=None),
            "good": _metrics(1.0, 1.5, 1.9),
            "strokey": _metrics(1.0, 1.0, 1.0, max_stroke=0.0835),
            "worse": _metrics(2.5, 1.0, 1.0)}
    out = {"bump": runs}
    for runs in out.values():
        for m in runs.values():
            v = check_limits(m, PARAMS, "bump", runs["passive"])
            m["limits_ok"], m["broken_limits"] = v.limits_ok, list(v.broken_limits)
    return out


def test_limits_name_the_broken_ones_against_independent_figures() -> None:
    # a stroke above 0.08 m, a negative pressure margin and two clips: three broken limits;
    # a force above A_p P_s is a fourth
    fmax = PARAMS.hydraulics.max_force
    m = _metrics(1, 1, 1, max_stroke=0.0835, min_pressure_margin=-3.76e6, clip_count=2,
                 max_actuator_force=1.01 * fmax)
    v = check_limits(m, PARAMS, "iso-D")
    assert not v.limits_ok
    assert v.broken_limits == ("stroke", "force", "pressure_margin", "pressure_clip")
    # the bump's road holding: 1.1 x passive's unloading, here 1.1 x 1.0 = 1.1
    ok = check_limits(_metrics(1, 1, 1, max_tyre_unload_ratio=1.09), PARAMS, "bump",
                      {"max_tyre_unload_ratio": 1.0})
    bad = check_limits(_metrics(1, 1, 1, max_tyre_unload_ratio=1.11), PARAMS, "bump-paper",
                       {"max_tyre_unload_ratio": 1.0})
    assert ok.limits_ok and bad.broken_limits == ("tyre_load",)
    # random road: RMS dynamic tyre load <= 1/3 of static
    assert check_limits(_metrics(1, 1, 1, rms_tyre_load_ratio=0.34), PARAMS,
                        "iso-C").broken_limits == ("tyre_load",)
    # an ideal actuator has no pressure margin: not applicable, not broken
    assert check_limits(_metrics(1, 1, 1, min_pressure_margin=None), PARAMS, "iso-C").limits_ok


def test_summary_states_the_verdicts_the_numbers_give() -> None:
    text = report.summary_block(_study())
    lines = {ln.split("|")[1].strip(): ln for ln in text.splitlines() if ln.startswith("| ")}
    # good: -50 / -25 / -5 %, all better, no limit broken
    assert "better: -50.0 / -25.0 / -5.0 %" in lines["good"] and lines["good"].endswith("ok |")
    assert "✗ stroke (bump)" in lines["strokey"]
    assert "mixed: +25.0 / -50.0 / -50.0 %" in lines["worse"]
    first = text.split("\n\n")[1]
    assert "within every limit: `good`." in first
    assert "breaking a limit: `strokey` (stroke (bump))" in first
    assert "Worse than passive on at least one headline figure: `worse`" in first


def test_detail_table_marks_the_broken_cell() -> None:
    table = report.detail_table("bump", _study()["bump"])
    row = next(ln for ln in table.splitlines() if ln.startswith("| strokey "))
    assert "**0.0835 ✗**" in row and row.rstrip().endswith("✗ stroke |")
    good = next(ln for ln in table.splitlines() if ln.startswith("| good "))
    assert "✗" not in good


def test_paper_block_uses_bump_paper_when_present() -> None:
    study = _study()
    assert "scenario `bump`" in report.paper_block(study)
    study["bump-paper"] = study["bump"]
    block = report.paper_block(study)
    assert "scenario `bump-paper`" in block
    # Table 4 of the paper, and ehas's RMPC row absent (no rmpc in this study)
    assert "| 2.375 | 2.759 | 2.090 |" in block and "32.5 % | 31.8 % | 45.4 %" in block


def _png(path: Path, width: int = 3, height: int = 2) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(width, height))
    fig.gca().plot(np.arange(5))
    fig.savefig(path, dpi=50)
    plt.close(fig)
    return path


def _write(tmp_path: Path) -> Path:
    figs = [_png(tmp_path / "bump_body_acc.png"), _png(tmp_path / "bump_reductions.png", 4)]
    report.write_compare_report(tmp_path, _study(), intro="A test study.", figures=figs)
    return tmp_path / "report.html"


def test_report_files_link_every_figure_and_html_embeds_them(tmp_path: Path) -> None:
    html_path = _write(tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert md.index("## Summary") < md.index("## Paper vs ehas") < md.index("## Detailed")
    for name in ("bump_body_acc.png", "bump_reductions.png"):
        assert f"]({name})" in md
    html = html_path.read_text()
    uris = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    assert len(uris) == 2
    assert base64.b64decode(uris[0]) == (tmp_path / "bump_body_acc.png").read_bytes()
    assert 'src="bump' not in html  # nothing refers to a file beside it


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(CHROMIUM is None, reason="no system Chromium (apt-get install -y chromium)")
def test_report_html_opens_offline_in_headless_chromium(tmp_path: Path) -> None:
    sync_api = pytest.importorskip("playwright.sync_api",
                                   reason="playwright not installed (pip install playwright)")
    html_path = _write(tmp_path)
    # move the page away from its figures: an embedded page must not need them
    alone = tmp_path / "alone"
    alone.mkdir()
    page_file = alone / "report.html"
    html_path.rename(page_file)
    args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"]
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=args, timeout=60_000)
        try:
            page = browser.new_page()
            requests: list[str] = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto(page_file.as_uri(), timeout=30_000)
            page.wait_for_load_state("load", timeout=30_000)
            widths = page.eval_on_selector_all(
                "img", "imgs => imgs.map(i => i.complete ? i.naturalWidth : 0)")
            title = page.title()
            headings = page.eval_on_selector_all("h2", "hs => hs.map(h => h.textContent)")
        finally:
            browser.close()
    assert len(widths) == 2 and all(w > 0 for w in widths), widths
    # figure widths: 3 in and 4 in at 50 dpi
    assert sorted(widths) == [150, 200]
    assert title == "ehas compare" and headings[0] == "Summary"
    assert all(u.startswith(("file:", "data:")) for u in requests)  # offline: nothing fetched
